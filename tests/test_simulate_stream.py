"""Streaming simulation: chunks of drops written as they finish give the in-memory bytes,
whatever the chunking; the disk estimate refuses what will not fit; EDMD trains from the
zarr chunks to the in-memory result."""

from __future__ import annotations

import copy
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from koopcli.io.artefacts import read_trajectories
from koopcli.models import TrainingSet
from koopcli.models.linear_fit import accumulate_gram, fit_edmd
from koopcli.observables import state_lift
from koopcli.params import load_params
from koopcli.simulation import plan, simulate_in_memory
from koopcli.stages import simulate
from koopcli.systems import get_system

from .conftest import koop, tiny_params_dict, write_params
from .test_cli import one_error_line, tree_digest


def block_params(tmp_path: Path, n_train: int = 11, n_val: int = 4) -> Path:
    raw = tiny_params_dict()
    raw["simulate"]["block"].update(n_train=n_train, n_val=n_val, duration=0.5)
    return write_params(tmp_path / "params.yaml", raw)


def peg_params(tmp_path: Path) -> Path:
    raw = {**tiny_params_dict(), "systems": {"peg": "peg"}}
    raw["simulate"] = {"peg": {"n_train": 3, "n_val": 2, "duration": 0.03, "dt": 1e-4}}
    raw.pop("cluster_rbf")
    raw["rbf_models"] = []
    raw["models"] = ["freeze"]
    raw["train"] = {"peg": {"stride": 1, "freeze": {}}}
    return write_params(tmp_path / "params.yaml", raw)


def two_entry_params(tmp_path: Path, n_train: tuple[int, int] = (6, 6), n_val: int = 3,
                     excitation: bool = False) -> Path:
    """Entries ``a`` and ``b`` of the block module with the same physics (``n_train`` of
    each may differ, as peg_u's 400 against peg's 2000)."""
    raw = tiny_params_dict()
    raw["systems"] = {"a": "block", "b": "block"}
    for name in ("simulate", "cluster_rbf", "train"):
        block = raw[name].pop("block")
        raw[name] = {"a": block, "b": copy.deepcopy(block)}
    for entry, n in zip(("a", "b"), n_train, strict=True):
        raw["simulate"][entry].update(n_train=n, n_val=n_val, duration=0.3)
        if excitation:
            raw["simulate"][entry]["excitation"] = {"u_max": [9.81]}
    return write_params(tmp_path / "params.yaml", raw)


def stored(path: Path, entry: str) -> dict[str, dict[str, np.ndarray]]:
    data = read_trajectories(path, entry)
    return {
        name: {"t": s.t, "x": s.x, **({} if s.u is None else {"u": s.u}), **s.per_sample,
               **s.per_trajectory}
        for name, s in (("train", data.train), ("val", data.val))
    }


def reference(params_path: Path, entry: str) -> dict[str, dict[str, Any]]:
    p = load_params(params_path)
    config = p.simulation(entry)
    sim = get_system(p.module(entry))(config)
    return simulate_in_memory(sim, p.seed, entry, config.n_train, config.n_val,
                              config.time_grid())


def array_digests(path: Path) -> dict[str, str]:
    from koopcli.io.store import open_group

    group = open_group(path, "trajectories", "`koop simulate`").group
    return {f"{s}/{n}": group[s][n].attrs["digest"] for s in ("train", "val")
            for n in group[s].array_keys()}


def assert_same_bytes(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for split in a:
        assert set(a[split]) == set(b[split]), split
        for name, value in a[split].items():
            other = np.asarray(b[split][name])
            assert value.dtype == other.dtype and value.shape == other.shape, (split, name)
            assert value.tobytes() == other.tobytes(), (split, name)


def test_plan_covers_every_drop_once_on_chunk_boundaries() -> None:
    chunks = plan(10, 4, 3)
    assert [(c.split, c.start, c.stop) for c in chunks] == [
        ("train", 0, 3), ("train", 3, 6), ("train", 6, 9), ("train", 9, 10),
        ("val", 0, 3), ("val", 3, 4),
    ]
    assert [i for c in chunks for i in c.drops] == list(range(14))


def test_streamed_block_equals_the_in_memory_path_whatever_the_chunks(tmp_path: Path) -> None:
    params = block_params(tmp_path)
    p = load_params(params)
    want = reference(params, "block")
    digests = []
    for rows in (3, 5):
        out = tmp_path / f"rows{rows}" / "trajectories.zarr"
        summary = simulate.run(p, "block", out, drops_per_chunk=rows)
        assert summary["n_train"] == 11 and summary["runner"] == "in-process"
        assert_same_bytes(stored(out, "block"), want)
        digests.append(array_digests(out))
    assert digests[0] == digests[1] and len(digests[0]) == 10
    # the default chunking is chunks of whole drops: a second run gives the same files
    a, b = tmp_path / "a.zarr", tmp_path / "b.zarr"
    simulate.run(p, "block", a)
    simulate.run(p, "block", b)
    assert tree_digest(a) == tree_digest(b)
    assert sorted(read_trajectories(a, "block").attrs["per_trajectory"]) == [
        "eval_end", "left_domain", "task_end"]


def test_per_drop_seeds_do_not_depend_on_n_train(tmp_path: Path) -> None:
    # drop i keeps its initial state when the set grows (it has its own stream)
    small = reference(block_params(tmp_path, n_train=5, n_val=2), "block")
    big = reference(block_params(tmp_path, n_train=7, n_val=2), "block")
    assert np.array_equal(small["train"]["x"][:, 0], big["train"]["x"][:5, 0])


def _shared_rows(a: np.ndarray, b: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (i, j) with row ``a[i]`` equal to ``b[j]`` (to 1e-12: LSODA's first sample is
    its own interpolation at t_0)."""
    close = np.abs(a[:, None, :] - b[None, :, :]).max(axis=-1) <= 1e-12
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(close), strict=True)]


@pytest.mark.parametrize(("n_train", "excitation"), [((6, 6), False), ((3, 6), True)])
def test_entries_of_one_module_draw_independent_drops(
        tmp_path: Path, n_train: tuple[int, int], excitation: bool) -> None:
    # issue 21: streams keyed by module gave `a` and `b` the same drops, and the validation
    # drops of the smaller entry (drops 3-5) were training drops 3-5 of the larger one, as
    # peg_u's validation starts were peg's training starts 400-479
    params = two_entry_params(tmp_path, n_train, excitation=excitation)
    p = load_params(params)
    sets = {}
    for entry in ("a", "b"):
        out = tmp_path / entry / "trajectories.zarr"
        simulate.run(p, entry, out, drops_per_chunk=2)
        sets[entry] = stored(out, entry)
        assert_same_bytes(sets[entry], reference(params, entry))
        assert ("u" in sets[entry]["train"]) == excitation
    x0 = {(e, s): sets[e][s]["x"][:, 0] for e in sets for s in ("train", "val")}
    for one, other in (("a", "b"), ("b", "a")):
        assert _shared_rows(x0[one, "val"], x0[other, "train"]) == [], (one, other)
        assert _shared_rows(x0[one, "train"], x0[other, "train"]) == [], (one, other)
        assert _shared_rows(x0[one, "val"], x0[other, "val"]) == [], (one, other)
    if excitation:
        # the inputs are keyed by entry too
        for split in ("train", "val"):
            ua, ub = sets["a"][split]["u"][:, :, 0], sets["b"][split]["u"][:, :, 0]
            assert not any(np.array_equal(r, q) for r in ua for q in ub), split


def test_streamed_peg_equals_the_in_memory_path(tmp_path: Path) -> None:
    params = peg_params(tmp_path)
    out = tmp_path / "trajectories.zarr"
    simulate.run(load_params(params), "peg", out, drops_per_chunk=2)
    got, want = stored(out, "peg"), reference(params, "peg")
    assert_same_bytes(got, want)
    assert got["train"]["contact"].dtype == np.int8
    assert "insertion_depth" in got["val"] and "first_two_point" in got["val"]


def test_simulate_refuses_what_will_not_fit_on_disk(tmp_path: Path, monkeypatch) -> None:
    params = block_params(tmp_path)
    real = shutil.disk_usage

    def full(path: Any) -> Any:
        usage = real(path)
        return type(usage)(usage.total, usage.total - 1000, 1000)

    monkeypatch.setattr(shutil, "disk_usage", full)
    data = tmp_path / "data"
    result = koop("simulate", "--system", "block", "--params", params, "--data-dir", data)
    err = one_error_line(result, "trajectories.zarr", "GiB", "free")
    assert "0.00 GiB free" in err
    assert not (data / "block" / "trajectories.zarr").exists()


# --- EDMD from zarr chunks ---------------------------------------------------------------


def test_chunkwise_edmd_equals_the_in_memory_fit(tmp_path: Path) -> None:
    params = block_params(tmp_path, n_train=13)
    out = tmp_path / "trajectories.zarr"
    simulate.run(load_params(params), "block", out, drops_per_chunk=3)
    eager = read_trajectories(out, "block").train.strided(2)
    lazy = read_trajectories(out, "block", lazy=True).train.strided(2)
    assert lazy.shape == eager.shape
    assert np.array_equal(lazy.length(), eager.length())
    in_memory = TrainingSet(eager.x, eager.length())
    chunked = lazy.training_set()
    assert chunked.n_pairs() == in_memory.n_pairs()
    lift = state_lift(2)
    # groups of windows that close inside a zarr chunk and span several chunks
    for max_pairs in (30, 100_000):
        G0, A0, n0 = accumulate_gram(lift, in_memory, max_pairs)
        G1, A1, n1 = accumulate_gram(lift, chunked, max_pairs)
        assert n0 == n1
        np.testing.assert_allclose(G1, G0, rtol=1e-12, atol=0)
        np.testing.assert_allclose(A1, A0, rtol=1e-12, atol=0)
    K0 = fit_edmd(lift, in_memory, 1e-10).K
    K1 = fit_edmd(lift, chunked, 1e-10).K
    np.testing.assert_allclose(K1, K0, rtol=0, atol=1e-12)
    assert np.array_equal(K1, K0)  # the same groups of windows: the same bits


def test_lazy_read_checks_digests(tmp_path: Path) -> None:
    import zarr

    params = block_params(tmp_path)
    out = tmp_path / "trajectories.zarr"
    simulate.run(load_params(params), "block", out, drops_per_chunk=4)
    from .conftest import unpacked

    with unpacked(out) as group:
        x = zarr.open_array(store=str(group / "train" / "x"), mode="r+")
        x[0, 0, 0] = 123.0
    from koopcli.errors import ArtefactError

    with pytest.raises(ArtefactError, match="digest|checksum|corrupt"):
        read_trajectories(out, "block", lazy=True)


def test_train_fits_edmd_from_the_chunks_to_the_in_memory_model(tmp_path: Path) -> None:
    from koopcli.io.artefacts import read_model, read_rbf
    from koopcli.models import FitContext, get_model

    params = block_params(tmp_path, n_train=12)
    data = tmp_path / "data"
    common = ["--system", "block", "--params", params, "--data-dir", data]
    for step in (["simulate"], ["cluster-rbf", "--model", "rbf"], ["train", "--model", "rbf"],
                 ["train", "--model", "dmd"]):
        result = koop(step[0], *common, *step[1:])
        assert result.exit_code == 0, (step, result.output)
    p = load_params(params)
    split = read_trajectories(data / "block" / "trajectories.zarr", "block").train.strided(
        p.stride("block"))
    in_memory = TrainingSet(split.x, split.length())
    rbf = read_rbf(data / "block" / "rbf" / "rbf.zarr", "block", "rbf").members
    for model, lifts in (("rbf", rbf), ("dmd", [None])):
        estimator = get_model(model).estimator(p.model_config_for("block", model))
        stored_members = read_model(data / "block" / "models" / f"{model}.zarr", "block",
                                    model).members
        for member, lift in zip(stored_members, lifts, strict=True):
            want = estimator.fit(in_memory, FitContext(seed=0, rbf=lift)).model
            assert np.array_equal(member.K, want.K), model
