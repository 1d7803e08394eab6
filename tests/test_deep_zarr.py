"""Deep models trained from a store read chunk by chunk: the in-memory model, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from koopcli.models.base import FitContext, FitResult, TrainingSet  # noqa: E402
from koopcli.models.combined import Combined, CombinedConfig  # noqa: E402
from koopcli.models.deep.source import chunked_scaling, part_view  # noqa: E402
from koopcli.models.dkn import Dkn, DknConfig  # noqa: E402
from koopcli.observables.rbf import RbfLift  # noqa: E402
from koopcli.observables.scaling import StateScaling  # noqa: E402
from tests.deep_helpers import chunked, friction_block  # noqa: E402

# 60 trajectories of 121 samples; 256 windows of 9 samples per epoch read 2304 samples at
# a time, 19 trajectories: the train part (48) takes three reads, the validation part one.
SMALL = dict(
    n_observables=8,
    hidden_widths=(16,),
    k=8,
    batch_size=64,
    windows_per_epoch=256,
    max_epochs=3,
    patience=50,
    val_fraction=0.2,
    val_windows=128,
    lr=3e-3,
    refit=True,
)


@pytest.fixture(scope="module")
def block_set() -> TrainingSet:
    x = friction_block(60, 121, seed=3)
    # task windows of various lengths, some too short for a window
    length = np.random.default_rng(4).integers(5, 122, size=60)
    return TrainingSet(x, length)


@pytest.fixture(scope="module")
def block_rbf(block_set) -> RbfLift:
    x = block_set.samples()
    centers = x[np.random.default_rng(0).choice(len(x), 6, replace=False)]
    return RbfLift(centers=centers, scaling=StateScaling.fit(x), eps=1.0)


def leaves(tree, prefix=""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from leaves(value, f"{prefix}{key}/")
        else:
            yield f"{prefix}{key}", np.asarray(value)


def assert_same_fit(a: FitResult, b: FitResult) -> None:
    """Same model bytes, same history, same facts."""
    la, lb = dict(leaves(a.model.to_arrays())), dict(leaves(b.model.to_arrays()))
    assert la.keys() == lb.keys()
    for key in la:
        assert la[key].tobytes() == lb[key].tobytes(), key
    assert a.model.attrs() == b.model.attrs()
    assert a.history == b.history
    assert a.info == b.info


def test_chunked_scaling_is_state_scaling_fit_bit_for_bit(block_set):
    data, _ = chunked(block_set, block_rows=7)
    scaling, n_steps = chunked_scaling(data, max_rows=3)  # blocks of 7 in runs of 3
    want = StateScaling.fit(block_set.samples())
    assert n_steps == 121
    assert scaling.mean.tobytes() == want.mean.tobytes()
    assert scaling.std.tobytes() == want.std.tobytes()
    # and over a part: the rows kept are those asked for, in order
    idx = np.array([1, 5, 6, 30, 59])
    view = part_view(data, idx)
    np.testing.assert_array_equal(np.concatenate(list(view.blocks())), block_set.x[idx])
    np.testing.assert_array_equal(view.rows(np.array([3, 0]))[0], block_set.x[[30, 1]])
    part = TrainingSet(block_set.x[idx], block_set.length[idx])
    assert chunked_scaling(view)[0].std.tobytes() == StateScaling.fit(part.samples()).std.tobytes()


@pytest.mark.parametrize("family", ["dkn", "combined"])
def test_zarr_path_trains_the_in_memory_model_bit_for_bit(block_set, block_rbf, family):
    if family == "dkn":
        est, ctx = Dkn(DknConfig(**SMALL)), FitContext(seed=5)
    else:
        est, ctx = Combined(CombinedConfig(**SMALL)), FitContext(seed=5, rbf=block_rbf)
    in_memory = est.fit(block_set, ctx)
    data, log = chunked(block_set)
    streamed = est.fit(data, ctx)
    assert_same_fit(in_memory, streamed)
    # never every trajectory at once: groups of 19 of the 60 (48 train, 12 val)
    assert log.requests and max(log.requests) <= 19
    # the blocks are read by the scaling (two passes) and the refit (one), nothing else
    assert log.passes == 3


def test_validation_read_in_groups_agrees_to_rounding(block_set):
    """Validation rollouts summed group by group differ from the one-shot sum only in the
    order of the additions; everything else stays bit for bit."""
    cfg = DknConfig(**{**SMALL, "windows_per_epoch": 32, "max_epochs": 2})  # 2 rows a read
    in_memory = Dkn(cfg).fit(block_set, FitContext(seed=1))
    data, log = chunked(block_set)
    streamed = Dkn(cfg).fit(data, FitContext(seed=1))
    assert max(log.requests) <= 2
    np.testing.assert_array_equal(streamed.model.K, in_memory.model.K)
    for key in in_memory.history:
        if key not in ("val_rollout_nrmse", "val_refit_nrmse"):
            assert streamed.history[key] == in_memory.history[key], key
    for key in ("val_rollout_nrmse", "val_refit_nrmse"):
        np.testing.assert_allclose(streamed.history[key], in_memory.history[key], rtol=1e-5)
    assert streamed.info["val_rollout_nrmse"] == pytest.approx(
        in_memory.info["val_rollout_nrmse"], rel=1e-12
    )


def test_zarr_path_resumes_from_its_checkpoint(block_set, tmp_path):
    cfg = DknConfig(**{**SMALL, "max_epochs": 4})
    straight = Dkn(cfg).fit(block_set, FitContext(seed=0))

    def stop_at_2(epoch, total, info):
        if epoch == 2:
            raise KeyboardInterrupt

    ctx = dict(seed=0, workdir=tmp_path, fingerprint="abc")
    with pytest.raises(KeyboardInterrupt):
        Dkn(cfg).fit(chunked(block_set)[0], FitContext(progress=stop_at_2, **ctx))
    seen: list[int] = []
    resumed = Dkn(cfg).fit(
        chunked(block_set)[0], FitContext(progress=lambda e, n, i: seen.append(e), **ctx)
    )
    assert resumed.info["resumed_from_epoch"] == 2 and seen == [3, 4]
    np.testing.assert_array_equal(resumed.model.K, straight.model.K)
    assert resumed.history == straight.history


def test_a_chunked_set_that_cannot_read_rows_is_refused(block_set):
    data, _ = chunked(block_set)
    blind = type(data)(data.blocks, data.length, data.n_state)
    with pytest.raises(ValueError, match="read_rows"):
        Dkn(DknConfig(**SMALL)).fit(blind, FitContext(seed=0))
