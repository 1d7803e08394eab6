"""Shared fixtures: tiny params written by the tests themselves, strict numerics."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml


def tiny_params_dict() -> dict[str, Any]:
    """A study small enough to run all stages in a few seconds."""
    return {
        "seed": 0,
        "systems": ["block"],
        "models": ["rbf", "rbf_uniform"],
        "simulate": {"block": {"n_train": 10, "n_val": 4, "duration": 1.0, "dt": 0.01}},
        "cluster_rbf": {
            "block": {"n_centers": 20, "n_centers_combined": 6, "eps": 0.6, "kmeans_n_init": 1}
        },
        "train": {"device": "cpu", "block": {"stride": 1, "rbf": {"ridge": 1e-8}}},
        "evaluate": {"horizons": [10, 50]},
        "report": {"n_examples": 2},
    }


@pytest.fixture
def tiny_params(tmp_path: Path) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(tiny_params_dict()))
    return path


@pytest.fixture(autouse=True)
def _strict_numerics():
    # underflow is routine inside scipy solvers and exp of large negatives
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        yield
