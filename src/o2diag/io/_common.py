"""Helpers shared by the file formats: metadata encoding and flag storage."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from o2diag import __version__
from o2diag.conventions import is_flag

#: Key under which o2diag stores its metadata in a file.
METADATA_KEY = "o2diag"


def encode_metadata(metadata: dict[str, Any], raster: float) -> str:
    """Metadata as one deterministic JSON string (sorted keys), with the raster."""
    payload = {"format": 1, "o2diag_version": __version__, "raster": raster,
               "metadata": metadata}
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)


def decode_metadata(text: str | None) -> tuple[dict[str, Any], float | None]:
    """Inverse of :func:`encode_metadata`; tolerant of absent or foreign text."""
    if not text:
        return {}, None
    try:
        payload = json.loads(text)
    except ValueError:
        return {}, None
    if not isinstance(payload, dict):
        return {}, None
    meta = payload.get("metadata", {})
    raster = payload.get("raster")
    return (meta if isinstance(meta, dict) else {}), (
        float(raster) if isinstance(raster, int | float) else None)


def storage_array(name: str, values: NDArray[np.float64]) -> NDArray[Any]:
    """Flags that hold only 0/1 are stored as uint8, everything else as float64."""
    if is_flag(name) and np.all((values == 0) | (values == 1)):
        return values.astype(np.uint8)
    return values
