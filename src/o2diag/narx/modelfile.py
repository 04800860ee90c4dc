"""Model files ``.o2m`` (DESIGN.md §4): one zip archive holding ``model.json`` and
``weights.npz``, read in memory (never extracted; ``allow_pickle=False``), written atomically.

Loading never runs code: the JSON is data, the arrays are plain numbers, the archive may hold
exactly those two members, and every shape is checked against the architecture it declares.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from o2diag import __version__
from o2diag._files import atomic_path
from o2diag.exceptions import FileFormatError, ParameterError
from o2diag.narx.model import NARX
from o2diag.narx.network import Network
from o2diag.narx.trainers import TrainingHistory

__all__ = ["FORMAT_VERSION", "load", "model_document", "save"]

FORMAT_VERSION = 1
_MEMBERS = {"model.json", "weights.npz"}
_MAX_MEMBER = 64 * 1024 * 1024


def _narx_doc(model: NARX) -> dict[str, Any]:
    """One fitted network's description (everything but its weights)."""
    model._check_fitted()
    return {
        "params": {k: (list(v) if isinstance(v, tuple) else v)
                   for k, v in model.get_params().items()},
        "output_lags": model.output_lags_, "input_lags": model.input_lags_,
        "sizes": list(model.network_.sizes), "n_features_in": model.n_features_in_,
        "scaling": {"range": list(model.scaling_range), "min": model.scale_min_.tolist(),
                    "max": model.scale_max_.tolist()},
        "training": {"stop": model.history_.stop, "best_epoch": model.history_.best_epoch,
                     "epochs": len(model.history_.train),
                     "train": model.history_.train, "validation": model.history_.validation},
        "metrics": model.metrics_,
    }


def save(model: Any, path: str | os.PathLike[str], metadata: dict[str, Any] | None = None
         ) -> Path:
    """Write a fitted NARX, or a fitted :class:`~o2diag.narx.committee.NARXCommittee`, (and
    the pipeline's metadata) as an ``.o2m`` file, atomically.

    A committee's file describes every member in ``model.json`` (``kind``
    ``"narx_committee"``) and holds their weights as ``theta_0``, ``theta_1``, … in
    ``weights.npz``: the same two members, the same safety rules.

    Parameters
    ----------
    model : NARX or NARXCommittee
        A fitted model.
    path : path-like
        Target file.
    metadata : dict, optional
        JSON-ready description the pipeline adds: raster, channel names, preprocessing,
        training ranges, enable configuration, thresholds.
    """
    from o2diag.narx.committee import NARXCommittee

    head = {"format": "o2diag-model", "format_version": FORMAT_VERSION,
            "o2diag_version": __version__,
            "lag_convention": "samples of the raster; k means lags 1..k (MATLAB narxnet)"}
    if isinstance(model, NARXCommittee):
        model._check_fitted()
        doc = {**head, "kind": "narx_committee",
               "committee": {"folds": model.folds, "seeds": model.seeds,
                             "structures": [p.get_params() | {"hidden": list(p.hidden)}
                                            for p in model.prototypes_],
                             "members_info": model.members_info_,
                             "fold_rms": model.fold_rms_.tolist(),
                             "fold_fit": model.fold_fit_.tolist()},
               "members": [_narx_doc(m) for m in model.members_],
               "metadata": metadata or {}}
        arrays = {f"theta_{i}": m.theta_ for i, m in enumerate(model.members_)}
    else:
        doc = {**head, "kind": "narx", **_narx_doc(model), "metadata": metadata or {}}
        arrays = {"theta": model.theta_}
    text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=True)
    weights = io.BytesIO()
    np.savez(weights, **arrays)
    target = Path(path)
    with atomic_path(target) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in (("model.json", text.encode()), ("weights.npz", weights.getvalue())):
            info = zipfile.ZipInfo(name, date_time=(2000, 1, 1, 0, 0, 0))  # reproducible
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, data)
    return target


def _read_members(path: Path) -> dict[str, bytes]:
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise FileFormatError(f"{path}: not an o2diag model file (not a zip archive: {exc})"
                              ) from None
    with zf:
        names = {i.filename for i in zf.infolist()}
        if names != _MEMBERS:
            raise FileFormatError(f"{path}: a model file holds exactly model.json and "
                                  f"weights.npz, found {sorted(names)}")
        out = {}
        for info in zf.infolist():
            if info.file_size > _MAX_MEMBER:
                raise FileFormatError(f"{path}: member {info.filename} claims "
                                      f"{info.file_size} bytes")
            try:
                out[info.filename] = zf.read(info)
            except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as exc:
                raise FileFormatError(f"{path}: member {info.filename} is damaged ({exc})"
                                      ) from None
    return out


def _narx_from_doc(doc: dict[str, Any], theta: Any, path: Path) -> NARX:
    """One network from its description and weights, every check made."""
    if theta.dtype != np.float64 or theta.ndim != 1:
        raise FileFormatError(f"{path}: theta must be a 1-D float64 array, is "
                              f"{theta.dtype} {theta.shape}")
    try:
        params = dict(doc["params"])
        if isinstance(params.get("hidden"), list):
            params["hidden"] = tuple(params["hidden"])
        if isinstance(params.get("scaling_range"), list):
            params["scaling_range"] = tuple(params["scaling_range"])
        model = NARX(**params)
        sizes = tuple(int(v) for v in doc["sizes"])
        n_linear = int(bool(model.linear_term))
        net = Network(sizes[0], tuple(h - n_linear for h in sizes[1:-1]), model.activation,
                      n_linear=n_linear)
        if net.sizes != sizes or sizes[-1] != 1:
            raise FileFormatError(f"{path}: declared layer sizes {sizes} are inconsistent")
        if theta.size != net.n_parameters:
            raise FileFormatError(f"{path}: theta has {theta.size} weights, the declared "
                                  f"architecture {sizes} needs {net.n_parameters}")
        model.output_lags_ = [int(v) for v in doc["output_lags"]]
        model.input_lags_ = [[int(v) for v in lj] for lj in doc["input_lags"]]
        model.n_features_in_ = int(doc["n_features_in"])
        width = len(model.output_lags_) + sum(len(lj) for lj in model.input_lags_)
        if width != sizes[0] or len(model.input_lags_) != model.n_features_in_:
            raise FileFormatError(f"{path}: delay lines ({width} taps) do not match the "
                                  f"network's {sizes[0]} inputs")
        lo = np.asarray(doc["scaling"]["min"], dtype=np.float64)
        hi = np.asarray(doc["scaling"]["max"], dtype=np.float64)
        if lo.shape != (model.n_features_in_ + 1,) or hi.shape != lo.shape:
            raise FileFormatError(f"{path}: scaling has {lo.shape} values for "
                                  f"{model.n_features_in_} inputs + output")
        model.scale_min_, model.scale_max_ = lo, hi
        hist = TrainingHistory(train=list(doc["training"]["train"]),
                               validation=list(doc["training"]["validation"]),
                               stop=str(doc["training"]["stop"]),
                               best_epoch=int(doc["training"]["best_epoch"]))
        model.history_ = hist
        model.metrics_ = dict(doc["metrics"])
    except FileFormatError:
        raise
    except (KeyError, TypeError, ValueError, ParameterError) as exc:
        raise FileFormatError(f"{path}: model.json is incomplete or malformed "
                              f"({type(exc).__name__}: {exc})") from None
    model.theta_ = theta.copy()
    model.network_ = net
    return model


def load(path: str | os.PathLike[str]) -> tuple[Any, dict[str, Any]]:
    """Read an ``.o2m`` file: the fitted NARX (or NARX committee) and the pipeline's
    metadata.

    Parameters
    ----------
    path : path-like
        The model file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such model file")
    members = _read_members(path)
    try:
        doc = json.loads(members["model.json"].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise FileFormatError(f"{path}: model.json is not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != "o2diag-model":
        raise FileFormatError(f"{path}: model.json is not an o2diag model description")
    if doc.get("format_version") != FORMAT_VERSION:
        raise FileFormatError(f"{path}: model format version {doc.get('format_version')!r}; "
                              f"this o2diag reads version {FORMAT_VERSION}")
    kind = doc.get("kind", "narx")
    n = len(doc.get("members") or []) if kind == "narx_committee" else 1
    expected = {"theta"} if kind == "narx" else {f"theta_{i}" for i in range(n)}
    if kind not in ("narx", "narx_committee") or (kind == "narx_committee" and n == 0):
        raise FileFormatError(f"{path}: model kind {kind!r} with {n} members is not one "
                              "o2diag reads")
    try:
        with np.load(io.BytesIO(members["weights.npz"]), allow_pickle=False) as npz:
            if set(npz.files) != expected:
                names = ", ".join(repr(k) for k in sorted(expected)[:3])
                raise FileFormatError(f"{path}: weights.npz must hold exactly {names}"
                                      f"{' …' if len(expected) > 3 else ''}, holds "
                                      f"{sorted(npz.files)[:5]}")
            thetas = {k: np.asarray(npz[k]) for k in expected}
    except FileFormatError:
        raise
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise FileFormatError(f"{path}: weights.npz is not a plain numeric array file "
                              f"({exc})") from None
    if kind == "narx":
        return _narx_from_doc(doc, thetas["theta"], path), dict(doc.get("metadata", {}))
    from o2diag.narx.committee import NARXCommittee

    try:
        info = dict(doc["committee"])
        prototypes = []
        for params in info["structures"]:
            params = dict(params)
            params["hidden"] = tuple(params["hidden"])
            if isinstance(params.get("scaling_range"), list):
                params["scaling_range"] = tuple(params["scaling_range"])
            prototypes.append(NARX(**params))
        committee = NARXCommittee(prototypes, folds=int(info["folds"]),
                                  seeds=int(info["seeds"]))
        committee.members_ = [_narx_from_doc(m, thetas[f"theta_{i}"], path)
                              for i, m in enumerate(doc["members"])]
        committee.prototypes_ = prototypes
        committee.members_info_ = [dict(m) for m in info["members_info"]]
        committee.fold_rms_ = np.asarray(info["fold_rms"], dtype=np.float64)
        # files written before the fit % was kept: unknown
        committee.fold_fit_ = np.asarray(info.get("fold_fit", [float("nan")] * n),
                                         dtype=np.float64)
        committee.n_features_in_ = committee.members_[0].n_features_in_
    except FileFormatError:
        raise
    except (KeyError, TypeError, ValueError, ParameterError) as exc:
        raise FileFormatError(f"{path}: the committee in model.json is incomplete or "
                              f"malformed ({type(exc).__name__}: {exc})") from None
    if len({m.n_features_in_ for m in committee.members_}) != 1 or \
            len(committee.members_info_) != n or committee.fold_rms_.shape != (n,) or \
            committee.fold_fit_.shape != (n,):
        raise FileFormatError(f"{path}: the committee's {n} members do not agree")
    return committee, dict(doc.get("metadata", {}))


def model_document(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The model file's ``model.json`` as a dict (after :func:`load`'s checks), for model
    cards and reports.

    Parameters
    ----------
    path : path-like
        The model file.
    """
    load(path)  # every check, before the description is trusted
    doc = json.loads(_read_members(Path(path))["model.json"].decode("utf-8"))
    return dict(doc)
