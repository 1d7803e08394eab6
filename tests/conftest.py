"""Shared fixtures: tiny params written by the tests themselves, strict numerics."""

from __future__ import annotations

import hashlib
import shutil
import sys
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

DVC_BIN = shutil.which("dvc") or str(Path(sys.executable).with_name("dvc"))
"""The ``dvc`` of this environment (on PATH, else beside the running Python)."""

TINY_MODELS = ["freeze", "dmd", "knn", "poly"]
TINY_RBF_MODELS = ["rbf", "rbf_uniform"]


def tiny_params_dict() -> dict[str, Any]:
    """A block-only study small enough to run every stage in a few seconds."""
    return {
        "seed": 0,
        "systems": {"block": "block"},
        "models": list(TINY_MODELS),
        "rbf_models": list(TINY_RBF_MODELS),
        "simulate": {"block": {"n_train": 10, "n_val": 4, "duration": 1.0, "dt": 0.01}},
        "cluster_rbf": {
            "block": {
                "rbf": {"n_centers": 12, "eps": 0.6, "placement": "kmeans", "kmeans_n_init": 1},
                "rbf_uniform": {"n_centers": 12, "eps": 0.6, "placement": "uniform"},
            }
        },
        "train": {
            "block": {
                "stride": 1,
                "freeze": {},
                "dmd": {},
                "knn": {"k": 2},
                "poly": {"degree": 3},
                "rbf": {"ridge": 1e-8},
                "rbf_uniform": {"ridge": 1e-8},
            }
        },
        "evaluate": {"horizons": [10, 50], "n_boot": 200},
        "report": {"n_examples": 2},
    }


def write_params(path: Path, raw: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(raw))
    return path


def write_block_trajectories(path: Path, train: Any, val: Any, params: Any) -> None:
    """Write splits ``train``/``val`` made by a test as the block trajectory set that the
    parsed ``params`` would simulate (its stored params and fingerprint are current)."""
    from koopcli.io.artefacts import write_trajectories
    from koopcli.params import dump
    from koopcli.stages.freshness import simulation_fingerprint

    config = params.simulation("block")
    write_trajectories(path, train, val, {
        "system": "block",
        "entry": "block",
        "state_names": ["x", "xdot"],
        "state_units": ["m", "m/s"],
        "dt": config.dt,
        "params": dump(config),
        "fingerprint": simulation_fingerprint(params, "block"),
    })


@pytest.fixture
def tiny_params(tmp_path: Path) -> Path:
    return write_params(tmp_path / "params.yaml", tiny_params_dict())


@pytest.fixture(autouse=True)
def _strict_numerics():
    # underflow is routine inside scipy solvers and exp of large negatives
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        yield


@dataclass(frozen=True)
class Study:
    """A tiny study run through every stage by the CLI: its params, data and reports."""

    params: Path
    data: Path
    reports: Path


def output_digests(folder: Path, metrics: Path) -> dict[str, str]:
    """sha256 of every file under a stage's output ``folder`` and of its ``metrics`` file,
    keyed by the path relative to the folder's parent."""
    files = sorted(p for p in folder.rglob("*") if p.is_file()) + [metrics]
    return {str(p.relative_to(folder.parent)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in files}


def file_digest(path: Path) -> str:
    """One hash over every file under ``path`` (a zarr group) or of ``path`` itself."""
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(path.parent)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@contextmanager
def unpacked(artefact: Path) -> Iterator[Path]:
    """Artefact ``artefact`` (packed into one zip by ``koopcli.io.store``) as a group folder
    to change or damage in place; on leaving, the folder is packed back over the artefact."""
    from koopcli.io.store import pack

    assert zipfile.is_zipfile(artefact), f"{artefact} is not a packed artefact"
    folder = artefact.with_name(artefact.name + ".unpacked")
    with zipfile.ZipFile(artefact) as archive:
        archive.extractall(folder)
    try:
        yield folder
        pack(folder, artefact)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def as_folder(artefact: Path) -> Path:
    """Replace packed artefact ``artefact`` by its group folder (what koop wrote before it
    packed artefacts, and still reads), for tests that change it in place between reads."""
    folder = artefact.with_name(artefact.name + ".folder")
    with zipfile.ZipFile(artefact) as archive:
        archive.extractall(folder)
    artefact.unlink()
    folder.rename(artefact)
    return artefact


def koop(*args: str | Path):
    """Invoke the ``koop`` app in-process (stderr apart from stdout)."""
    from typer.testing import CliRunner

    from koopcli.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def run_study(params: Path, data: Path, reports: Path, entry: str = "block") -> None:
    """simulate, cluster-rbf and train for every model, evaluate (as ``eval``), report."""
    import yaml as _yaml

    raw = _yaml.safe_load(params.read_text())
    common = ["--system", entry, "--params", params, "--data-dir", data]
    steps = [["simulate", *common]]
    steps += [["cluster-rbf", *common, "--model", m] for m in raw["rbf_models"]]
    steps += [["train", *common, "--model", m] for m in raw["models"] + raw["rbf_models"]]
    steps += [
        ["eval", *common],
        ["report", "--params", params, "--data-dir", data, "--out-dir", reports],
    ]
    for step in steps:
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory: pytest.TempPathFactory) -> Study:
    """The tiny block study, run once per session; tests must not modify it (copy it)."""
    root = tmp_path_factory.mktemp("study")
    study = Study(
        write_params(root / "params.yaml", tiny_params_dict()), root / "data", root / "reports"
    )
    run_study(study.params, study.data, study.reports)
    return study
