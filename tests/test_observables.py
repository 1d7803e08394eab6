"""Contract of every dictionary (``DICTIONARIES``) and lift (``LIFTS``), and the monomials.

A new dictionary or lift kind must pass these unchanged: fitted on small data it returns
a :class:`Lift` whose ``transform`` maps (..., n_state) to (..., n_out), and whose arrays
and description rebuild, through ``lift_from_arrays`` and through zarr, a lift with
bit-identical observables.
"""

from __future__ import annotations

import json
from math import comb
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from koopcli.io.store import open_group, write_group
from koopcli.observables import (
    DICTIONARIES,
    LIFTS,
    Concat,
    Lift,
    RbfLift,
    StateScaling,
    lift_from_arrays,
    state_lift,
)
from koopcli.observables.constant import ConstantLift
from koopcli.observables.encoder import ACTIVATIONS, EncoderLift
from koopcli.observables.identity import IdentityLift
from koopcli.observables.polynomial import (
    Polynomial,
    PolynomialConfig,
    PolynomialLift,
    monomial_exponents,
)

N_STATE = 3

# Small settings per dictionary; a dictionary not listed here must fit with its defaults.
SMALL_CONFIGS: dict[str, dict] = {
    "rbf": {"n_centers": 6, "eps": "nearest", "placement": "kmeans", "kmeans_n_init": 1},
    "polynomial": {"degree": 3},
}


def samples(n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, N_STATE)) * [1.0, 10.0, 0.01] + [0.0, 5.0, -1.0]


def random_scaling(rng: np.random.Generator, n: int = N_STATE) -> StateScaling:
    return StateScaling(mean=rng.normal(size=n), std=rng.uniform(0.5, 2.0, size=n))


def random_encoder(
    rng: np.random.Generator,
    hidden: tuple[int, ...] = (5, 4),
    n_obs: int = 3,
    activation: str = "elu",
) -> EncoderLift:
    widths = (N_STATE, *hidden, n_obs)
    return EncoderLift(
        weights=tuple(
            rng.normal(size=(o, i)) for i, o in zip(widths[:-1], widths[1:], strict=True)
        ),
        biases=tuple(rng.normal(size=o) for o in widths[1:]),
        activation=activation,
        scaling=random_scaling(rng),
    )


def random_rbf(rng: np.random.Generator, n_rbf: int = 4) -> RbfLift:
    return RbfLift(rng.normal(size=(n_rbf, N_STATE)), random_scaling(rng), eps=0.8)


# One example of every lift kind; the registry test below fails until a new kind has one.
LIFT_EXAMPLES = {
    "identity": lambda rng: IdentityLift(N_STATE),
    "constant": lambda rng: ConstantLift(N_STATE),
    "rbf": random_rbf,
    "polynomial": lambda rng: PolynomialLift(
        monomial_exponents(N_STATE, 2, 3), random_scaling(rng)
    ),
    "encoder": random_encoder,
    "concat": lambda rng: state_lift(N_STATE, random_encoder(rng), random_rbf(rng)),
}


def fit_dictionary(name: str) -> Lift:
    cls = DICTIONARIES[name]
    config = cls.Config.model_validate(SMALL_CONFIGS.get(name, {}))
    x = samples()
    focus = np.zeros(x.shape[0], bool)
    focus[::3] = True
    return cls(config).fit(x, np.random.default_rng(0), focus)


def assert_round_trips(lift: Lift, tmp_path: Path | None = None) -> None:
    x = samples(17, seed=9)
    arrays = lift.to_arrays()
    attrs = json.loads(json.dumps(lift.describe()))  # what io stores is JSON
    assert attrs["kind"] == lift.kind and LIFTS[lift.kind] is type(lift)
    assert (attrs["n_in"], attrs["n_out"]) == (lift.n_in, lift.n_out)
    back = lift_from_arrays(arrays, attrs)
    assert type(back) is type(lift)
    np.testing.assert_array_equal(back.transform(x), lift.transform(x))
    assert back.describe() == lift.describe()
    if tmp_path is not None:
        path = tmp_path / "lift.zarr"
        write_group(path, "lift", {"lift": arrays}, {"lift": attrs})
        art = open_group(path, "lift", "the test")
        again = lift_from_arrays(art.tree("lift"), art.attrs["lift"])
        np.testing.assert_array_equal(again.transform(x), lift.transform(x))


def assert_shapes(lift: Lift) -> None:
    n_out = lift.n_out
    assert lift.n_in == N_STATE and n_out >= 1
    x = samples(24, seed=3)
    z = lift.transform(x)
    assert z.shape == (24, n_out) and z.dtype == np.float64 and np.all(np.isfinite(z))
    # other batch shapes take other BLAS paths: equal to round-off, not bit for bit
    np.testing.assert_allclose(
        lift.transform(x.reshape(2, 3, 4, N_STATE)),
        z.reshape(2, 3, 4, n_out),
        rtol=1e-13,
        atol=1e-14,
    )
    np.testing.assert_allclose(lift.transform(x[5]), z[5], rtol=1e-13, atol=1e-14)
    assert lift.parameter_count() == sum(np.asarray(v).size for v in _leaves(lift.to_arrays()))


def _leaves(tree: dict):
    for value in tree.values():
        if isinstance(value, dict):
            yield from _leaves(value)
        else:
            yield value


@pytest.mark.parametrize("name", sorted(DICTIONARIES))
def test_every_dictionary_fits_a_lift_that_round_trips(name: str, tmp_path: Path) -> None:
    lift = fit_dictionary(name)
    assert isinstance(lift, Lift) and lift.kind in LIFTS
    assert_shapes(lift)
    assert_round_trips(lift, tmp_path)
    # fitting is a function of the data and the generator
    np.testing.assert_array_equal(
        fit_dictionary(name).transform(samples(5)), lift.transform(samples(5))
    )


@pytest.mark.parametrize("name", sorted(DICTIONARIES))
def test_every_dictionary_config_forbids_unknown_keys(name: str) -> None:
    with pytest.raises(ValidationError, match="Extra inputs"):
        DICTIONARIES[name].Config.model_validate({"no_such_setting": 1})


def test_every_lift_kind_has_an_example() -> None:
    assert set(LIFT_EXAMPLES) == set(LIFTS)


@pytest.mark.parametrize("kind", sorted(LIFTS))
def test_every_lift_kind_round_trips(kind: str, tmp_path: Path) -> None:
    lift = LIFT_EXAMPLES[kind](np.random.default_rng(1))
    assert lift.kind == kind
    assert_shapes(lift)
    assert_round_trips(lift, tmp_path)


def test_lift_from_arrays_refuses_unknown_kinds_and_wrong_sizes() -> None:
    with pytest.raises(ValueError, match="unknown lift kind 'wavelet'"):
        lift_from_arrays({}, {"kind": "wavelet"})
    lift = random_rbf(np.random.default_rng(2))
    attrs = {**lift.describe(), "n_out": lift.n_out + 1}
    with pytest.raises(ValueError, match="recorded size"):
        lift_from_arrays(lift.to_arrays(), attrs)
    enc = random_encoder(np.random.default_rng(3))
    attrs = {**enc.describe(), "hidden_widths": [5, 5]}
    with pytest.raises(ValueError, match="hidden widths"):
        lift_from_arrays(enc.to_arrays(), attrs)
    with pytest.raises(ValueError, match="parts"):
        lift_from_arrays({}, {"kind": "concat", "parts": []})


def test_state_lift_puts_the_state_then_the_constant_first() -> None:
    rng = np.random.default_rng(4)
    rbf = random_rbf(rng)
    lift = state_lift(N_STATE, rbf)
    x = samples(10)
    z = lift.transform(x)
    assert z.shape == (10, N_STATE + 1 + rbf.n_rbf)
    np.testing.assert_array_equal(z[:, :N_STATE], x)
    np.testing.assert_array_equal(z[:, N_STATE], 1.0)
    np.testing.assert_array_equal(z[:, N_STATE + 1 :], rbf.transform(x))
    assert lift.slices() == {
        "0:identity": slice(0, 3),
        "1:constant": slice(3, 4),
        "2:rbf": slice(4, 8),
    }
    # the identity lift returns a copy, never a view the caller could alias
    x0 = x.copy()
    IdentityLift(N_STATE).transform(x)[:] = 0
    np.testing.assert_array_equal(x, x0)


def test_concat_refuses_mismatched_or_no_parts() -> None:
    with pytest.raises(ValueError, match="different lengths"):
        Concat([IdentityLift(2), IdentityLift(3)])
    with pytest.raises(ValueError, match="at least one"):
        Concat([])
    with pytest.raises(ValueError, match="components"):
        IdentityLift(2).transform(np.zeros((4, 3)))


@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_encoder_with_every_activation_round_trips(name: str) -> None:
    lift = random_encoder(np.random.default_rng(5), activation=name)
    assert_shapes(lift)
    assert_round_trips(lift)


def test_encoder_refuses_broken_layers() -> None:
    rng = np.random.default_rng(6)
    good = random_encoder(rng)
    with pytest.raises(ValueError, match="unknown activation"):
        EncoderLift(good.weights, good.biases, "sigmoid", good.scaling)
    with pytest.raises(ValueError, match="one bias per weight"):
        EncoderLift(good.weights, good.biases[:-1], "elu", good.scaling)
    with pytest.raises(ValueError, match="do not chain"):
        EncoderLift((good.weights[0], good.weights[0]), good.biases[:2], "elu", good.scaling)


# --- monomials -----------------------------------------------------------------------


def test_monomial_exponents_two_states_degree_two_to_three() -> None:
    exps = monomial_exponents(2, 2, 3)
    assert exps.shape == (7, 2)
    np.testing.assert_array_equal(exps, [[2, 0], [1, 1], [0, 2], [3, 0], [2, 1], [1, 2], [0, 3]])


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5), st.integers(0, 4), st.integers(0, 4))
def test_monomial_counts_and_degrees(n_state: int, lo: int, extra: int) -> None:
    hi = lo + extra
    exps = monomial_exponents(n_state, lo, hi)
    want = sum(comb(n_state + d - 1, d) for d in range(lo, hi + 1))
    assert exps.shape == (want, n_state)
    degrees = exps.sum(1)
    assert degrees.min(initial=lo) >= lo and degrees.max(initial=hi) <= hi
    assert len({tuple(r) for r in exps}) == want  # no monomial twice


def test_polynomial_values_by_hand() -> None:
    scaling = StateScaling(mean=np.array([1.0, -2.0]), std=np.array([2.0, 0.5]))
    lift = PolynomialLift(monomial_exponents(2, 2, 3), scaling)
    x = np.array([[3.0, -1.0], [1.0, -2.0]])
    a, b = (x[:, 0] - 1.0) / 2.0, (x[:, 1] + 2.0) / 0.5  # (1, 2) and (0, 0)
    want = np.stack([a**2, a * b, b**2, a**3, a**2 * b, a * b**2, b**3], axis=1)
    np.testing.assert_allclose(lift.transform(x), want, rtol=1e-15)
    np.testing.assert_array_equal(lift.transform(x)[0], [1, 2, 4, 1, 2, 4, 8])


def test_polynomial_dictionary_standardises_on_the_data() -> None:
    x = samples()
    lift = Polynomial(PolynomialConfig(degree=2, min_degree=1)).fit(x, np.random.default_rng(0))
    assert lift.n_out == N_STATE + comb(N_STATE + 1, 2)
    z = lift.transform(x)
    # the degree-1 monomials are the standardised states: zero mean, unit std
    np.testing.assert_allclose(z[:, :N_STATE].mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z[:, :N_STATE].std(0), 1.0, rtol=1e-12)


def test_polynomial_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="min_degree=4 is above degree=3"):
        Polynomial(PolynomialConfig(degree=3, min_degree=4)).fit(
            samples(), np.random.default_rng(0)
        )
    for bad in ({"degree": 0}, {"degree": 9}, {"min_degree": -1}):
        with pytest.raises(ValidationError):
            PolynomialConfig(**bad)
    with pytest.raises(ValueError, match="non-negative"):
        PolynomialLift(np.array([[-1, 2]]), StateScaling(np.zeros(2), np.ones(2)))
    with pytest.raises(ValueError, match="do not match"):
        PolynomialLift(np.array([[1, 2, 0]]), StateScaling(np.zeros(2), np.ones(2)))


def test_state_scaling_is_stored_one_way_under_the_names_the_artefacts_use() -> None:
    """Issue 33: ``StateScaling`` has its module and one stored form; every holder keeps the
    array names its artefacts (and ``koop export``) always had."""
    from koopcli.models.knn import NearestTrajectories
    from koopcli.models.knn_state import NearestSamples
    from koopcli.observables import scaling

    rng = np.random.default_rng(5)
    s = random_scaling(rng)
    assert StateScaling is scaling.StateScaling
    stored = s.to_arrays()
    assert list(stored) == ["scale_mean", "scale_std"]
    assert list(s.to_arrays("norm")) == ["norm_mean", "norm_std"]
    assert all(v.dtype == np.float64 for v in stored.values())
    back = StateScaling.from_arrays({**stored, "other": np.zeros(1)})
    assert back.mean.tobytes() == s.mean.tobytes() and back.std.tobytes() == s.std.tobytes()
    x = rng.normal(size=(4, 5, N_STATE))
    holders = {
        ("centers", "scale_mean", "scale_std"): RbfLift(rng.normal(size=(4, N_STATE)), s, 0.5),
        ("exponents", "scale_mean", "scale_std"): PolynomialLift(
            monomial_exponents(N_STATE, 2, 2), s),
        ("norm_mean", "norm_std", "w0", "b0", "w1", "b1"): random_encoder(rng, (5,)),
        ("trajectories", "scale_mean", "scale_std"): NearestTrajectories(x, s, 2),
        ("windows", "length", "scale_mean", "scale_std"): NearestSamples(
            x, np.array([5, 3, 4, 2]), s, 2),
    }
    for names, holder in holders.items():
        arrays = holder.to_arrays()
        assert tuple(arrays) == names, type(holder).__name__
        again = type(holder).from_arrays(arrays, holder.attrs()).to_arrays()
        assert {k: v.tobytes() for k, v in again.items()} == {
            k: v.tobytes() for k, v in arrays.items()}
