"""Input selection (thesis §4.3, DESIGN.md §2.2): PCA and an output-aware ranking."""

from o2diag.select.pca import (
    CANDIDATE_INPUTS,
    InputRank,
    PCAResult,
    principal_components,
    rank_inputs,
)

__all__ = ["CANDIDATE_INPUTS", "InputRank", "PCAResult", "principal_components", "rank_inputs"]
