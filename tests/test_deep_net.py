"""The numpy side of the deep models: activations, spectral clipping, arrays round trip."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from koopcli.models.base import LinearKoopman
from koopcli.models.combined import CombinedConfig
from koopcli.models.dkn import DknConfig
from koopcli.models.spectral import (
    clip_spectral_radius,
    scaled_to_state_units,
    spectral_radius,
    state_units_to_scaled,
)
from koopcli.observables import Concat, state_lift
from koopcli.observables.encoder import ACTIVATIONS, EncoderLift
from koopcli.observables.rbf import RbfLift
from koopcli.observables.scaling import StateScaling


def random_encoder(rng, n_state=3, hidden=(7, 5), n_obs=4, activation="elu") -> EncoderLift:
    widths = (n_state, *hidden, n_obs)
    return EncoderLift(
        weights=tuple(
            rng.normal(size=(o, i)) for i, o in zip(widths[:-1], widths[1:], strict=True)
        ),
        biases=tuple(rng.normal(size=o) for o in widths[1:]),
        activation=activation,
        scaling=StateScaling(mean=rng.normal(size=n_state), std=rng.uniform(0.5, 2, n_state)),
    )


def random_rbf(rng, n_state=3, n_rbf=6) -> RbfLift:
    return RbfLift(
        centers=rng.normal(size=(n_rbf, n_state)),
        scaling=StateScaling(mean=rng.normal(size=n_state), std=rng.uniform(0.5, 2, n_state)),
        eps=0.7,
    )


def test_importing_the_models_does_not_import_torch():
    code = (
        "import sys, koopcli.models, koopcli.models.dkn, koopcli.models.combined, "
        "koopcli.models.spectral, koopcli.models.deep.config, koopcli.observables, "
        "koopcli.io.artefacts, koopcli.stages.evaluate; "
        "sys.exit(1 if 'torch' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_the_deep_family_is_one_package_whose_settings_restore_torch():
    """Issue 33: the deep models' nine modules are ``models/deep/``, not ``models/deep_*``;
    the torch settings a fit runs under (shared with the modal fits) have a public home."""
    from pathlib import Path

    import koopcli.models

    root = Path(koopcli.models.__file__).parent
    assert not sorted(root.glob("deep_*.py"))
    assert sorted(p.stem for p in (root / "deep").glob("*.py")) == [
        "__init__", "checkpoint", "config", "export", "fit", "loss", "net", "settings",
        "source", "trainer", "windows"]
    torch = pytest.importorskip("torch")
    from koopcli.models.deep.settings import torch_settings

    threads = torch.get_num_threads()
    with torch_settings("cpu"):
        assert torch.get_num_threads() >= 1
    assert torch.get_num_threads() == threads


@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_numpy_activations_match_torch(name):
    torch = pytest.importorskip("torch")
    from koopcli.models.deep.net import TORCH_ACTIVATIONS

    a = np.concatenate([np.linspace(-30, 30, 601), [-1e-8, 0.0, 1e-8, 19.999, 20.001]])
    expected = TORCH_ACTIVATIONS[name]()(torch.as_tensor(a, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(ACTIVATIONS[name](a), expected, rtol=1e-15, atol=1e-300)


def test_clip_spectral_radius_moves_only_the_outside_eigenvalues():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(6, 6))
    lam = np.array([1.3, 0.5, -0.2, 0.9, 0.0, 0.0])
    D = np.diag(lam)
    D[4:, 4:] = [[0.8, 0.9], [-0.9, 0.8]]  # complex pair of modulus 1.2
    K = V @ D @ np.linalg.inv(V)
    out = clip_spectral_radius(K, 1.0)
    assert np.isrealobj(out)
    got = np.sort_complex(np.linalg.eigvals(out))
    pair = 1.0 / np.hypot(0.8, 0.9) * np.array([0.8 - 0.9j, 0.8 + 0.9j])
    want = np.sort_complex(np.array([1.0, 0.5, -0.2, 0.9, *pair]))
    np.testing.assert_allclose(got, want, atol=1e-10)
    np.testing.assert_array_equal(clip_spectral_radius(0.5 * np.eye(3), 1.0), 0.5 * np.eye(3))


def test_clip_spectral_radius_handles_a_defective_matrix():
    K = np.array([[1.5, 1.0], [0.0, 1.5]])  # a Jordan block: no eigenvector basis
    assert spectral_radius(clip_spectral_radius(K, 1.0)) <= 1.0 + 1e-9


def test_state_unit_similarity_round_trips_and_keeps_the_spectrum():
    rng = np.random.default_rng(1)
    Ks = rng.normal(size=(5, 5))
    std = np.array([0.1, 30.0])
    K = scaled_to_state_units(Ks, std)
    np.testing.assert_allclose(state_units_to_scaled(K, std), Ks, rtol=1e-15)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(K)), np.sort_complex(np.linalg.eigvals(Ks)), atol=1e-10
    )


@pytest.mark.parametrize("with_rbf", [False, True], ids=["dkn", "combined"])
def test_arrays_round_trip_is_bit_identical(with_rbf):
    """A deep model is a LinearKoopman on [x, 1, g(x), (RBF(x))]; its arrays rebuild it."""
    import json

    rng = np.random.default_rng(2)
    enc = random_encoder(rng)
    rbf = random_rbf(rng) if with_rbf else None
    lift = state_lift(3, enc, *([rbf] if rbf else []))
    n_lift = 3 + 1 + 4 + (rbf.n_rbf if rbf else 0)
    assert lift.n_out == n_lift
    K = 0.3 * rng.normal(size=(n_lift, n_lift))
    model = LinearKoopman(K, np.eye(3, n_lift), lift)
    arrays, attrs = model.to_arrays(), json.loads(json.dumps(model.attrs()))
    back = LinearKoopman.from_arrays(arrays, attrs)
    x = rng.normal(size=(5, 3))
    np.testing.assert_array_equal(back.lift.transform(x), model.lift.transform(x))
    np.testing.assert_array_equal(back.rollout(x, 20), model.rollout(x, 20))
    assert isinstance(back.lift, Concat)
    assert [p.kind for p in back.lift.parts] == (
        ["identity", "constant", "encoder"] + (["rbf"] if rbf else [])
    )
    enc_attrs = attrs["lift"]["parts"][2]
    assert enc_attrs["hidden_widths"] == [7, 5] and enc_attrs["n_out"] == 4


def test_lift_puts_the_states_first():
    rng = np.random.default_rng(3)
    enc = random_encoder(rng, hidden=())
    model = LinearKoopman(np.eye(8), np.eye(3, 8), state_lift(3, enc))
    x = rng.normal(size=(2, 4, 3))
    z = model.lift.transform(x)
    assert z.shape == (2, 4, 8)
    np.testing.assert_array_equal(z[..., :3], x)
    np.testing.assert_array_equal(z[..., 3], 1.0)
    np.testing.assert_array_equal(model.rollout(x[:, 0], 3)[:, -1], x[:, 0])


def test_model_checks_its_lift_against_K():
    rng = np.random.default_rng(4)
    lift = state_lift(3, random_encoder(rng), random_rbf(rng))  # 3 + 1 + 4 + 6 = 14
    with pytest.raises(ValueError, match="the lift maps 3 states to 14 observables"):
        LinearKoopman(np.eye(8), np.eye(3, 8), lift)


def test_config_defaults_are_table_one_and_validate():
    c = CombinedConfig()
    assert (c.n_observables, c.gamma_g, c.gamma_y, c.gamma_rbf, c.k, c.gamma_d) == (
        200,
        0.1,
        1.0,
        0.1,
        20,
        0.95,
    )
    assert c.spectral_radius_max == 1.0
    with pytest.raises(ValidationError):
        DknConfig(gamma_rbf=0.1)  # the DKN has no RBF term
    with pytest.raises(ValidationError):
        DknConfig(lr=0.0)
    with pytest.raises(ValidationError):
        DknConfig(gamma_d=1.5)
    with pytest.raises(ValidationError):
        DknConfig(hidden_widths=(16, 0))
    with pytest.raises(ValidationError):
        DknConfig(activation="sigmoid")
    with pytest.raises(ValidationError):
        DknConfig(spectral_radius_max=0.0)
    with pytest.raises(ValidationError):
        c.lr = 1.0  # frozen
