"""``o2diag map``: a channel map proposed from the logs themselves, checked by loading the
first log through it (:mod:`o2diag.io.proposal`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["propose_map"]


def propose_map(files: list[str | os.PathLike[str]], output: str | os.PathLike[str] | None = None,
                delimiter: str | None = None, decimal: str | None = None) -> dict[str, Any]:
    """Propose a channel map for ``files``, check it on the first, and write it.

    Parameters
    ----------
    files : list of path-like
        The logs (the first decides; the others must hold the chosen columns).
    output : path-like, optional
        Where to write the TOML (atomically); None: not written.
    delimiter, decimal : str, optional
        CSV only: column separator and decimal mark (detected by default).

    Returns
    -------
    dict
        ``toml`` (the map's text), ``channels`` (each choice with its evidence), ``refused``,
        ``missing``, ``notes``, ``check`` (what loading the first log through the map gave)
        and ``output``.
    """
    from o2diag.io import read_raw
    from o2diag.io.channelmap import channel_map_from_dict
    from o2diag.io.proposal import propose_channel_map
    from o2diag.io.raw import build_recording

    raws = [read_raw(f, delimiter=delimiter, decimal=decimal) for f in files]
    proposal = propose_channel_map(raws)
    text = proposal.to_toml()
    cmap = channel_map_from_dict(proposal.to_dict(), str(output or "proposed map"))
    rec = build_recording(raws[0], cmap)
    check = {"duration": rec.duration, "channels": list(rec.channels),
             "fuel_cut_source": rec.metadata.get("fuel_cut_source"),
             "fallbacks": rec.metadata.get("fallbacks", {})}
    if output is not None:
        from o2diag._files import write_text

        write_text(output, text)
    return {"kind": "channel_map_proposal", "version": 1, **proposal.summary(),
            "toml": text, "check": check, "output": str(output) if output else None,
            "files": [Path(f).name for f in files]}
