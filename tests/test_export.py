"""The fitted models in your own code: ``koopcli.load_model`` and ``koop export``.

A tiny block study (with and without a recorded input) is trained through the CLI; the
exported NPZ and JSON files are rolled out by docs/export.md's plain-numpy block and must give
koop's own rollout. Lifts and operators the tiny study has no model for (an encoder, a
bilinear ``N``) are exported from models the tests build.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

import koopcli
from koopcli.api import Model
from koopcli.models import LinearKoopman
from koopcli.observables import Concat, state_lift
from koopcli.observables.encoder import EncoderLift
from koopcli.observables.polynomial import PolynomialLift, monomial_exponents
from koopcli.observables.rbf import RbfLift, StateScaling
from koopcli.stages import export as stage

from .conftest import koop, write_params

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "export.md"

MODELS = ["freeze", "dmd", "knn", "poly"]
RBF_MODELS = ["rbf"]


def example(name: str) -> str:
    """The docs/export.md code block that follows ``<!-- example: name -->``."""
    text = GUIDE.read_text()
    match = re.search(rf"<!-- example: {re.escape(name)} -->\n```python\n(.*?)```", text,
                      re.S)
    assert match, f"docs/export.md has no example {name!r}"
    return match.group(1)


def plain_rollout(exported: Path, x0: np.ndarray, n_steps: int,
                  u: np.ndarray | None = None) -> tuple[dict[str, Any], np.ndarray]:
    """Run docs/export.md's plain-numpy block on ``exported``; its meta and rollout."""
    scope: dict[str, Any] = {"exported": exported, "x0": x0, "n_steps": n_steps, "u": u}
    exec(compile(example("numpy-rollout"), "docs/export.md", "exec"), scope)  # noqa: S102
    return scope["meta"], scope["x_plain"]


def study_params() -> dict[str, Any]:
    block = {"n_train": 8, "n_val": 3, "duration": 0.6, "dt": 0.01}
    forced = {**block, "excitation": {"u_max": [9.81], "hold_range": [0.05, 0.2]}}
    models = {"freeze": {}, "dmd": {}, "knn": {"k": 2}, "poly": {"degree": 2},
              "rbf": {"ridge": 1e-8}}
    rbf = {"rbf": {"n_centers": 8, "eps": 0.6, "placement": "kmeans", "kmeans_n_init": 1,
                   "replicates": 2}}
    return {
        "seed": 0,
        "systems": {"block": "block", "block_u": "block"},
        "models": MODELS,
        "rbf_models": RBF_MODELS,
        "simulate": {"block": block, "block_u": forced},
        "cluster_rbf": {"block": rbf, "block_u": rbf},
        "train": {"block": {"stride": 1, **models}, "block_u": {"stride": 1, **models}},
        "evaluate": {"horizons": [10], "n_boot": 200},
    }


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("export")
    params = write_params(root / "params.yaml", study_params())
    data = root / "data"
    for entry in ("block", "block_u"):
        common = ["--system", entry, "--params", params, "--data-dir", data]
        steps = [["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"]]
        steps += [["train", *common, "--model", m] for m in MODELS + RBF_MODELS]
        for step in steps:
            result = koop(*step)
            assert result.exit_code == 0, (step, result.output)
    return params, data


def val_states(data: Path, entry: str) -> tuple[np.ndarray, np.ndarray | None]:
    from koopcli.io.artefacts import read_trajectories

    val = read_trajectories(data / entry / "trajectories.zarr", entry).val
    return val.x, val.u


# --- load_model ----------------------------------------------------------------------


def test_load_model_gives_the_member_and_what_it_predicts(study: tuple[Path, Path]) -> None:
    from koopcli.io.artefacts import read_model

    _, data = study
    path = data / "block_u" / "models" / "rbf.zarr"
    stored = read_model(path, "block_u", "rbf")
    model = koopcli.load_model(path, member=1)
    assert model.fitted.kind == "linear" and model.is_koopman
    assert (model.entry, model.name, model.member, model.n_members) == ("block_u", "rbf", 1, 2)
    assert model.state_names == ("x", "xdot") and model.state_units == ("m", "m/s")
    assert len(model.input_names) == 1 and model.input_units == ("N",)
    assert model.dt == pytest.approx(0.01)
    member = stored.members[1]
    np.testing.assert_array_equal(model.K, member.K)
    np.testing.assert_array_equal(model.B, member.B)
    np.testing.assert_array_equal(model.C, member.C)
    assert model.N is None
    assert model.K.shape == (model.n_lift, model.n_lift) == (2 + 1 + 8, 2 + 1 + 8)
    x, u = val_states(data, "block_u")
    n = x.shape[1] - 1
    np.testing.assert_array_equal(model.rollout(x[:, 0], n, u), member.rollout(x[:, 0], n, u))
    np.testing.assert_array_equal(model.lift(x[0]), member.lift.transform(x[0]))
    # one measured state: the next steps, lifted afresh there
    ahead = model.predict(x[1, 5], 7, u[1, 5:12])
    assert ahead.shape == (7, 2)
    np.testing.assert_array_equal(ahead, member.rollout(x[1, 5][None], 7, u[1:2, 5:12])[0, 1:])
    # member 0 is another fit
    assert not np.array_equal(koopcli.load_model(path).K, model.K)


def test_load_model_of_a_yardstick_rolls_out_but_has_no_operators(
        study: tuple[Path, Path]) -> None:
    _, data = study
    model = koopcli.load_model(data / "block" / "models" / "knn.zarr")
    assert not model.is_koopman
    x, _ = val_states(data, "block")
    assert model.rollout(x[:, 0], 5).shape == (x.shape[0], 6, 2)
    with pytest.raises(TypeError, match="no K"):
        _ = model.K


def test_load_model_errors_name_the_path(study: tuple[Path, Path], tmp_path: Path) -> None:
    from koopcli.errors import ArtefactError

    _, data = study
    with pytest.raises(ArtefactError, match="not found"):
        koopcli.load_model(tmp_path / "nope.zarr")
    with pytest.raises(ArtefactError, match="member 5 does not exist; it holds 2"):
        koopcli.load_model(data / "block" / "models" / "rbf.zarr", member=5)
    with pytest.raises(ArtefactError, match="'trajectories' artefact, expected 'model'"):
        koopcli.load_model(data / "block" / "trajectories.zarr")


# --- koop export: docs/export.md's plain numpy reproduces koop's rollout -------------------


@pytest.mark.parametrize("fmt", ["npz", "json"])
@pytest.mark.parametrize(("entry", "name"), [("block", "rbf"), ("block", "poly"),
                                             ("block", "dmd"), ("block_u", "rbf"),
                                             ("block_u", "poly")])
def test_exported_rollout_in_plain_numpy(study: tuple[Path, Path], tmp_path: Path,
                                         entry: str, name: str, fmt: str) -> None:
    params, data = study
    out = tmp_path / f"{name}.{fmt}"
    result = koop("export", "--system", entry, "--model", name, "--format", fmt,
                  "--params", params, "--data-dir", data, "--out", out)
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.stdout
    x, u = val_states(data, entry)
    n = x.shape[1] - 1
    want = koopcli.load_model(data / entry / "models" / f"{name}.zarr").rollout(x[:, 0], n, u)
    meta, got = plain_rollout(out, x[:, 0], n, u)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert meta["layout"] == "koop-model" and meta["version"] == 1
    assert meta["kind"] == "linear" and meta["entry"] == entry and meta["model"] == name
    assert meta["state_names"] == ["x", "xdot"] and meta["dt"] == pytest.approx(0.01)
    assert meta["operators"] == (["B", "C", "K"] if entry == "block_u" else ["C", "K"])
    assert [p["kind"] for p in meta["lift"]][:2] == ["identity", "constant"]


def test_default_output_path_and_the_json_holds_exact_floats(study: tuple[Path, Path]
                                                             ) -> None:
    params, data = study
    result = koop("export", "--system", "block", "--model", "rbf", "--format", "json",
                  "--params", params, "--data-dir", data)
    assert result.exit_code == 0, result.output
    out = data / "block" / "export" / "rbf.json"
    doc = json.loads(out.read_text())
    model = koopcli.load_model(data / "block" / "models" / "rbf.zarr")
    np.testing.assert_array_equal(np.array(doc["K"]), model.K)
    rbf = doc["lift"][2]
    assert rbf["kind"] == "rbf" and rbf["eps"] == 0.6 and np.array(rbf["centers"]).shape == (8, 2)


# --- export: every array a lift or operator holds ------------------------------------


class _Bilinear(LinearKoopman):
    """A stand-in with the bilinear kind's arrays: ``z+ = K z + B u + sum_i u_i N_i z``."""

    kind: ClassVar[str] = "bilinear"

    def __init__(self, K, C, lift, B, N) -> None:
        super().__init__(K, C, lift, B)
        self.N = np.asarray(N, dtype=np.float64)

    def rollout(self, x0, n_steps, u=None):
        z = self.lift.transform(np.atleast_2d(x0))
        out = [z @ self.C.T]
        for t in range(n_steps):
            z = z @ self.K.T + u[:, t] @ self.B.T + np.einsum("ni,ijk,nk->nj", u[:, t],
                                                              self.N, z)
            out.append(z @ self.C.T)
        return np.stack(out, axis=1)

    def to_arrays(self):
        return {**super().to_arrays(), "N": self.N}


def _wrap(fitted: LinearKoopman, tmp_path: Path) -> Model:
    return Model(fitted=fitted, path=tmp_path / "m.zarr", entry="e", name="m", member=0,
                 n_members=1, dt=0.02, fingerprint="f",
                 state_names=tuple(f"s{j}" for j in range(fitted.n_state)),
                 state_units=("m",) * fitted.n_state)


def _export(model: Model, tmp_path: Path, fmt: str) -> Path:
    meta, arrays = stage.model_document(model)
    out = tmp_path / f"model.{fmt}"
    if fmt == "json":
        out.write_text(stage.to_json(meta, arrays))
    else:
        out.write_bytes(stage.to_npz(meta, arrays))
    return out


@pytest.mark.parametrize("fmt", ["npz", "json"])
@pytest.mark.parametrize("activation", ["tanh", "softplus", "elu", "silu", "relu"])
def test_every_lift_kind_and_a_bilinear_N_round_trip(tmp_path: Path, fmt: str,
                                                     activation: str) -> None:
    rng = np.random.default_rng(3)
    n, m = 3, 2
    scaling = StateScaling(mean=rng.normal(size=n), std=rng.uniform(0.5, 2, size=n))
    encoder = EncoderLift((rng.normal(size=(6, n)), rng.normal(size=(4, 6))),
                          (rng.normal(size=6), rng.normal(size=4)), activation, scaling)
    rbf = RbfLift(rng.normal(size=(5, n)), scaling, 0.7)
    poly = PolynomialLift(monomial_exponents(n, 2, 3), scaling)
    # a nested concatenation exports as its flat list of parts
    lift = Concat([state_lift(n, rbf), Concat([poly, encoder])])
    n_lift = lift.n_out
    K = 0.3 * rng.normal(size=(n_lift, n_lift)) / np.sqrt(n_lift)
    B = rng.normal(size=(n_lift, m))
    N = 0.05 * rng.normal(size=(m, n_lift, n_lift))
    fitted = _Bilinear(K, np.eye(n, n_lift), lift, B, N)
    out = _export(_wrap(fitted, tmp_path), tmp_path, fmt)
    x0 = rng.normal(size=(4, n))
    u = rng.uniform(-1, 1, size=(4, 12, m))
    meta, got = plain_rollout(out, x0, 12, u)
    np.testing.assert_allclose(got, fitted.rollout(x0, 12, u), rtol=1e-9, atol=1e-12)
    assert meta["kind"] == "bilinear" and meta["operators"] == ["B", "C", "K", "N"]
    assert [p["kind"] for p in meta["lift"]] == ["identity", "constant", "rbf", "polynomial",
                                                 "encoder"]
    assert sum(p["n_out"] for p in meta["lift"]) == n_lift


def test_npz_needs_no_pickle_and_meta_lists_each_parts_arrays(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    scaling = StateScaling(mean=np.zeros(3), std=np.ones(3))
    lift = state_lift(3, RbfLift(rng.normal(size=(4, 3)), scaling, 1.0))
    out = _export(_wrap(LinearKoopman(np.eye(8), np.eye(3, 8), lift), tmp_path), tmp_path,
                  "npz")
    with np.load(out, allow_pickle=False) as f:
        assert f["meta"].dtype == np.uint8
        keys = set(f.files)
    meta = stage.read_npz_meta(out)
    assert meta["lift"][2]["arrays"] == {"centers": "lift.2.centers",
                                         "scale_mean": "lift.2.scale_mean",
                                         "scale_std": "lift.2.scale_std"}
    assert keys == {"meta", "K", "C", "lift.2.centers", "lift.2.scale_mean",
                    "lift.2.scale_std"}


# --- bad input: exit 2, one line, nothing written ------------------------------------


def _one_error(result, *needles: str) -> None:
    assert result.exit_code == 2, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, result.stderr
    for needle in needles:
        assert needle in result.stderr, (needle, result.stderr)


def test_export_refusals(study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = study
    out = tmp_path / "out.npz"
    common = ["--params", params, "--data-dir", data, "--out", out]
    _one_error(koop("export", "--system", "block", "--model", "knn", *common),
               "'knn' is a 'knn' yardstick")
    _one_error(koop("export", "--system", "block", "--model", "rbf", "--format", "mat",
                    *common), "--format: 'mat'")
    _one_error(koop("export", "--system", "block", "--model", "rbf", "--member", "2",
                    *common), "member 2 does not exist")
    _one_error(koop("export", "--system", "cube", "--model", "rbf", *common),
               "'cube' is not a study entry")
    _one_error(koop("export", "--system", "block", "--model", "rbf", "--params", params,
                    "--data-dir", tmp_path, "--out", out), "not found; run `koop train")
    # params changed since training: the model is stale, as evaluate would say
    raw = study_params()
    raw["train"]["block"]["rbf"] = {"ridge": 1e-3}
    changed = write_params(tmp_path / "changed.yaml", raw)
    _one_error(koop("export", "--system", "block", "--model", "rbf", "--params", changed,
                    "--data-dir", data, "--out", out), "stale", "koop train --system block")
    assert not out.exists()
    assert list(tmp_path.glob(".out.npz*")) == []


def test_an_export_is_not_overwritten_by_a_refused_one(study: tuple[Path, Path],
                                                       tmp_path: Path) -> None:
    params, data = study
    out = tmp_path / "rbf.npz"
    common = ["--params", params, "--data-dir", data, "--out", out]
    assert koop("export", "--system", "block", "--model", "rbf", *common).exit_code == 0
    before = out.read_bytes()
    _one_error(koop("export", "--system", "block", "--model", "rbf", "--member", "9",
                    *common), "member 9")
    assert out.read_bytes() == before
    # the export is byte-stable: the same model gives the same file
    assert koop("export", "--system", "block", "--model", "rbf", *common).exit_code == 0
    assert out.read_bytes() == before


@pytest.mark.parametrize("fmt", ["npz", "json"])
def test_the_bilinear_kind_exports_its_N(tmp_path: Path, fmt: str) -> None:
    bilinear = pytest.importorskip("koopcli.models.bilinear")
    rng = np.random.default_rng(5)
    n, m = 2, 1
    scaling = StateScaling(mean=np.zeros(n), std=np.ones(n))
    lift = state_lift(n, RbfLift(rng.normal(size=(4, n)), scaling, 0.5))
    k = lift.n_out
    fitted = bilinear.BilinearKoopman(0.9 * np.eye(k), np.eye(n, k), lift,
                                      rng.normal(size=(k, m)),
                                      0.1 * rng.normal(size=(m, k, k)))
    out = _export(_wrap(fitted, tmp_path), tmp_path, fmt)
    x0 = rng.normal(size=(3, n))
    u = rng.uniform(-1, 1, size=(3, 15, m))
    meta, got = plain_rollout(out, x0, 15, u)
    assert meta["kind"] == "bilinear" and "N" in meta["operators"]
    np.testing.assert_allclose(got, fitted.rollout(x0, 15, u), rtol=1e-9, atol=1e-12)
