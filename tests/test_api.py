"""The public API: ``koopcli.load_trajectories`` gives x and u on a model's step, the one
``koopcli.load_model``'s rollout takes (issue 32: trajectories at 0.1 ms, models at 0.5 ms,
and nothing said to subsample)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

import koopcli
from koopcli.errors import KoopError
from koopcli.io.artefacts import read_trajectories

from .conftest import Study


@pytest.fixture
def study(tiny_study: Study, tmp_path: Path) -> Study:
    shutil.copytree(tiny_study.data, tmp_path / "data")
    shutil.copy(tiny_study.params, tmp_path / "params.yaml")
    return Study(tmp_path / "params.yaml", tmp_path / "data", tmp_path / "reports")


def test_the_public_names_are_exported() -> None:
    assert set(koopcli.__all__) == {"Model", "Trajectories", "load_model", "load_trajectories"}
    assert koopcli.load_trajectories is koopcli.api.load_trajectories


def test_trajectories_on_a_given_stride(study: Study) -> None:
    raw = read_trajectories(study.data / "block" / "trajectories.zarr", "block")
    data = koopcli.load_trajectories("block", "train", stride=3, data_dir=study.data,
                                     params=study.params)
    np.testing.assert_array_equal(data.x, raw.train.x[:, ::3])
    assert data.stride == 3 and data.dt == pytest.approx(0.03)
    assert data.data_dt == pytest.approx(0.01)
    np.testing.assert_allclose(data.t, np.arange(data.x.shape[1]) * 0.03, atol=1e-12)
    assert data.u is None and data.state_names == ("x", "xdot")
    assert data.state_units == ("m", "m/s")
    np.testing.assert_array_equal(data.length, np.minimum(raw.train.per_trajectory["task_end"]
                                                          // 3 + 1, data.x.shape[1]))


def test_the_step_of_the_study_and_of_a_model(study: Study) -> None:
    raw = yaml.safe_load(study.params.read_text())
    raw["train"]["block"]["stride"] = 2
    study.params.write_text(yaml.safe_dump(raw))
    data = koopcli.load_trajectories("block", data_dir=study.data, params=study.params)
    assert data.split == "val" and data.stride == 2   # train.block.stride
    model_path = study.data / "block" / "models" / "rbf.zarr"
    model = koopcli.load_model(model_path)
    on_model = koopcli.load_trajectories("block", model=model, data_dir=study.data,
                                         params=study.params)
    assert on_model.stride == 1 and on_model.dt == model.dt     # the model's own step
    assert koopcli.load_trajectories("block", model=model_path,
                                     data_dir=study.data).stride == 1
    x = on_model.x
    assert model.rollout(x[:, 0], x.shape[1] - 1).shape == x.shape
    with pytest.raises(KoopError, match="give one"):
        koopcli.load_trajectories("block", model=model, stride=2, data_dir=study.data)


def test_bad_requests_are_errors(study: Study, tmp_path: Path) -> None:
    with pytest.raises(KoopError, match="not a split"):
        koopcli.load_trajectories("block", "test", data_dir=study.data, params=study.params)
    with pytest.raises(KoopError, match="not found"):
        koopcli.load_trajectories("peg", data_dir=study.data, params=study.params)
    with pytest.raises(KoopError, match="give stride= or model="):
        koopcli.load_trajectories("block", data_dir=study.data, params=tmp_path / "none.yaml")
    with pytest.raises(KoopError, match="stride=0"):
        koopcli.load_trajectories("block", stride=0, data_dir=study.data)
