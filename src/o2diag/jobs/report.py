"""``o2diag report``: the one job that writes the report — it assembles what the other jobs
wrote into the workdir (:mod:`o2diag.report.html`), and runs none of them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["write_report"]


def write_report(workdir: str | Path, output: str | Path, model_path: str | Path | None = None,
                 channel_map: Any = None) -> Path:
    """Write the self-contained HTML report of a workdir, atomically.

    Parameters
    ----------
    workdir : path-like
        Where the jobs wrote their results (``--workdir``).
    output : path-like
        The HTML file.
    model_path : path-like, optional
        Default ``WORKDIR/model.o2m``.
    channel_map : ChannelMap or path-like, optional
        The training data's channel map; default the one stored in the model.
    """
    from o2diag.report.html import build_report

    return build_report(workdir, output, model_path, channel_map)
