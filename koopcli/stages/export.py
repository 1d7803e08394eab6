"""``koop export``: a fitted Koopman model in a plain file (NPZ or JSON) that code without koop
can evaluate (C++, MATLAB, plain numpy).

Layout (version 1; README, "Your own system"). Operators: ``K`` (n_lift, n_lift), ``C``
(n_state, n_lift), ``B`` (n_lift, n_input) when the model takes inputs, ``N`` (n_input,
n_lift, n_lift) for a bilinear model; any other operator array a model kind stores is
written under its own name too. One step::

    z_0 = lift(x_0);  z_{t+1} = K z_t + B u_t + sum_i u_{t,i} N_i z_t;  x_t = C z_t

The lift is a list of parts whose observables are concatenated in order. Each part has
``kind``, ``n_in``, ``n_out``, its scalars and its arrays:

- ``identity``: ``x``;  ``constant``: ``1``;
- ``rbf``: ``exp(-|s(x) - s(c_k)|^2 / eps)`` for each row ``c_k`` of ``centers``, with
  ``s(x) = (x - scale_mean) / scale_std``;
- ``polynomial``: ``prod_j s_j(x)^exponents[k, j]`` for each row of ``exponents``, same ``s``;
- ``encoder``: ``h = (x - norm_mean) / norm_std``; ``h = act(w_i h + b_i)`` for the hidden
  layers ``i < n_layers - 1``, then ``w_last h + b_last`` (``activation`` names ``act``).

JSON: one object; arrays are nested lists of float64 written exactly (shortest repr).
NPZ: the operator arrays under their names, part ``i``'s arrays under ``lift.<i>.<name>``,
and ``meta``, UTF-8 JSON bytes (uint8), holding everything else (the JSON document without
its arrays, each part listing its array keys).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np

from koopcli.api import Model, load_model
from koopcli.errors import KoopError, koop_command
from koopcli.observables import Concat, Lift
from koopcli.params import Params
from koopcli.stages.contract import takes_params

PARAMS_KEYS = ("seed", "train.{entry}.stride", "train.{entry}.{model}")
"""The params keys :func:`check_current` reads (``koopcli.stages.contract``): those a
model's freshness is checked with (``run`` itself reads the artefact only)."""

Format = Literal["npz", "json"]
FORMATS: tuple[str, ...] = ("npz", "json")
LAYOUT = "koop-model"
VERSION = 1


def lift_parts(lift: Lift) -> list[Lift]:
    """The lift's leaf parts in the order of their observables (concatenations flattened)."""
    if isinstance(lift, Concat):
        return [leaf for part in lift.parts for leaf in lift_parts(part)]
    return [lift]


def _flat_arrays(tree: dict[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat_arrays(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = np.asarray(value)
    return out


def part_document(part: Lift) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A leaf lift's scalars (``kind``, ``n_in``, ``n_out`` and its attrs) and arrays."""
    return dict(part.describe()), _flat_arrays(part.to_arrays())


def model_document(model: Model) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The exported model as ``(meta, arrays)``: JSON-plain facts and every array by its
    key in the NPZ layout (``K``, ``C``, ``B``, ``N``, ``lift.<i>.<name>``)."""
    if not model.is_koopman:
        raise KoopError(f"{model.path}: {model.name!r} is a {model.kind!r} yardstick, not a "
                        "lifted linear model, so it has no K, C and lift to export; export a "
                        "Koopman model (`koop list` shows their roles)")
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in model.arrays().items()}
    parts = []
    for i, part in enumerate(lift_parts(model.lift_map)):
        scalars, part_arrays = part_document(part)
        keys = {}
        for name, value in part_arrays.items():
            key = f"lift.{i}.{name}"
            keys[name] = key
            arrays[key] = value
        parts.append({**scalars, "arrays": keys})
    meta = {
        "layout": LAYOUT,
        "version": VERSION,
        "kind": model.kind,
        "entry": model.entry,
        "model": model.name,
        "member": model.member,
        "n_members": model.n_members,
        "fingerprint": model.fingerprint,
        "dt": model.dt,
        "n_state": model.n_state,
        "n_lift": model.n_lift,
        "n_input": model.n_input,
        "state_names": list(model.state_names),
        "state_units": list(model.state_units),
        "input_names": list(model.input_names),
        "input_units": list(model.input_units),
        "operators": sorted(k for k in arrays if not k.startswith("lift.")),
        "lift": parts,
    }
    return meta, arrays


def _plain(value: np.ndarray) -> Any:
    if value.dtype.kind in "iub":
        return value.astype(np.int64).tolist()
    return value.astype(np.float64).tolist()


def to_json(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    """One JSON object: ``meta`` with each operator at top level and each part's arrays
    inside the part (``arrays`` dropped: the values sit under their names)."""
    doc = {k: v for k, v in meta.items() if k != "lift"}
    for name in meta["operators"]:
        doc[name] = _plain(arrays[name])
    doc["lift"] = [
        {**{k: v for k, v in part.items() if k != "arrays"},
         **{name: _plain(arrays[key]) for name, key in part["arrays"].items()}}
        for part in meta["lift"]
    ]
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


def to_npz(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """NPZ bytes: the arrays under their keys and ``meta`` as UTF-8 JSON in a uint8 array
    (readable without pickle by numpy, cnpy, MATLAB's npy readers)."""
    buffer = io.BytesIO()
    blob = np.frombuffer(json.dumps(meta, allow_nan=False).encode(), dtype=np.uint8)
    np.savez(buffer, meta=blob, **arrays)
    return buffer.getvalue()


def read_npz_meta(path: str | Path) -> dict[str, Any]:
    """The ``meta`` document of an exported NPZ file."""
    with np.load(path, allow_pickle=False) as f:
        return json.loads(bytes(f["meta"]).decode())


def export_path(data_dir: Path, entry: str, model: str, fmt: str) -> Path:
    return data_dir / entry / "export" / f"{model}.{fmt}"


@takes_params(PARAMS_KEYS)
def check_current(params: Params, entry: str, model: str, model_path: Path,
                  trajectories: Path) -> None:
    """Refuse a model that is stale against ``params`` or the trajectories on disk (the
    checks ``evaluate`` makes), so an export is of the model the study reports."""
    from koopcli.io.artefacts import read_model, read_trajectory_fingerprint
    from koopcli.stages.freshness import check_model

    loaded = read_model(model_path, entry, model)
    data = SimpleNamespace(path=trajectories,
                           fingerprint=read_trajectory_fingerprint(trajectories, entry))
    check_model(params, entry, model, loaded, data)


def run(model_path: Path, out: Path, fmt: str, member: int = 0,
        trajectories: Path | None = None) -> dict[str, Any]:
    """Export member ``member`` of the model artefact at ``model_path`` to ``out``
    (``trajectories``: where its state names are read, default beside it)."""
    from koopcli.io.store import write_file_atomic

    if fmt not in FORMATS:
        raise KoopError(f"--format: {fmt!r} is not a format; choose one of {list(FORMATS)}")
    model = load_model(model_path, member, trajectories)
    meta, arrays = model_document(model)
    if not all(np.all(np.isfinite(a)) for a in arrays.values() if a.dtype.kind == "f"):
        retrain = koop_command("train", "--system", model.entry, "--model", model.name)
        raise KoopError(f"{model_path}: member {member} holds non-finite values; retrain it "
                        f"({retrain})")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(out, to_json(meta, arrays) if fmt == "json" else to_npz(meta, arrays))
    return {"kind": meta["kind"], "n_lift": meta["n_lift"], "n_state": meta["n_state"],
            "n_input": meta["n_input"], "parts": [p["kind"] for p in meta["lift"]],
            "n_members": model.n_members}
