"""The params contract (issue 33): a stage declares the keys it reads beside its ``run``, is
handed only those, and the DVC slices are those declarations."""

from __future__ import annotations

import importlib
import shutil
from pathlib import Path

import pytest

from koopcli.params import ScopedParams, UndeclaredParamsError, parse_params
from koopcli.stages import contract
from koopcli.stages import params_digest as pd

from .conftest import Study, koop, tiny_params_dict, write_params

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("kind", sorted(contract.STAGE_MODULES))
def test_a_declaration_read_from_source_is_the_module_constant(kind: str) -> None:
    """The params stage reads the declarations from the source (it imports no stage);
    the stage runs with the module's constant: they are one."""
    module = importlib.import_module(contract.STAGE_MODULES[kind])
    found = contract.read_declaration(contract.module_file(module.__name__))
    if not hasattr(module, "PARAMS_KEYS"):
        assert found is None and kind in contract.FALLBACK, kind
        return
    assert found is not None and found.keys == module.PARAMS_KEYS
    assert found.upstream == getattr(module, "UPSTREAM_KEYS", ())


def test_the_slices_are_the_stage_modules_declarations() -> None:
    from koopcli.stages import cluster_rbf, simulate, train

    assert pd.STAGE_KEYS["simulate"] == simulate.PARAMS_KEYS
    assert pd.STAGE_KEYS["cluster-rbf"] == cluster_rbf.PARAMS_KEYS
    assert pd.STAGE_KEYS["train"] == train.PARAMS_KEYS
    for kind in contract.DVC_KINDS:
        assert pd.STAGE_KEYS[kind] == contract.declaration(kind).keys


def test_reading_an_undeclared_key_names_it_and_the_declaration() -> None:
    params = parse_params(tiny_params_dict())

    @contract.takes_params(("seed", "train.{entry}.{model}"))
    def run(params, entry, model):
        params.model_config_for(entry, model)      # declared
        return params.stride(entry)                # not declared

    with pytest.raises(UndeclaredParamsError) as info:
        run(params, "block", "rbf")
    message = str(info.value)
    assert "'train.block.stride'" in message and "PARAMS_KEYS in" in message
    assert "declared: ['seed', 'train.block.rbf']" in message


def test_every_accessor_is_a_key_read() -> None:
    params = parse_params(tiny_params_dict())
    scoped = ScopedParams(params, ("seed",), "a test")
    for read in (lambda p: p.systems, lambda p: p.module("block"),
                 lambda p: p.simulation("block"), lambda p: p.models_of("block"),
                 lambda p: p.evaluate, lambda p: p.report, lambda p: p.top.rbf_models,
                 lambda p: p.rbf_set("block", "rbf"), lambda p: p.control("block"),
                 lambda p: p.simulate, lambda p: p.all_models):
        with pytest.raises(UndeclaredParamsError):
            read(scoped)
    assert scoped.seed == 0
    wide = ScopedParams(params, ("train.block",), "a test")
    assert wide.stride("block") == 1 and wide.model_config_for("block", "knn").k == 2
    assert ScopedParams(params, ("evaluate", "seed"), "x").dump() == {
        "seed": 0, "evaluate": params.dump()["evaluate"]}


def test_a_real_stage_that_reads_outside_a_declaration_fails(tiny_study: Study,
                                                             tmp_path: Path) -> None:
    """cluster-rbf's own body held to a narrower declaration: its read of its RBF block
    is refused, the artefact not written."""
    from koopcli.stages import cluster_rbf

    params = parse_params(tiny_params_dict())
    narrow = contract.takes_params(("seed",), cluster_rbf.UPSTREAM_KEYS)(
        cluster_rbf.run.__wrapped__)
    with pytest.raises(UndeclaredParamsError, match="'cluster_rbf.block.rbf'"):
        narrow(params, "block", "rbf", tiny_study.data / "block" / "trajectories.zarr",
               tmp_path / "rbf.zarr")
    assert not (tmp_path / "rbf.zarr").exists()
    cluster_rbf.run(params, "block", "rbf", tiny_study.data / "block" / "trajectories.zarr",
                    tmp_path / "rbf.zarr")   # as declared it runs
    assert (tmp_path / "rbf.zarr").exists()


def test_a_stage_validates_only_the_blocks_it_reads(tmp_path: Path) -> None:
    """The CLI builds a stage's params from its declared keys: a bad block of another stage
    is the params stage's to refuse (dvc repro runs it first), not simulate's."""
    raw = tiny_params_dict()
    raw["train"]["block"]["knn"]["kk"] = 3
    params = write_params(tmp_path / "params.yaml", raw)
    data = tmp_path / "data"
    assert koop("simulate", "--params", params, "--data-dir", data).exit_code == 0
    refused = koop("train", "--model", "knn", "--params", params, "--data-dir", data)
    assert refused.exit_code == 2 and "train.block.knn.kk: unknown key" in refused.stderr
    assert koop("train", "--model", "dmd", "--params", params,
                "--data-dir", data).exit_code == 0
    full = koop("digest-params", "--params", params, "--data-dir", data)
    assert full.exit_code == 2 and "train.block.knn.kk" in full.stderr


def test_an_absent_model_block_slices_as_an_empty_one() -> None:
    """Issue 33: `{}` blocks were dropped from params.yaml; their slices did not change, and
    an added `{}` reruns nothing."""
    raw = tiny_params_dict()
    absent = dict(raw, train={"block": {k: v for k, v in raw["train"]["block"].items()
                                        if k != "freeze"}})
    empty = dict(raw, train={"block": {**raw["train"]["block"], "freeze": {}}})
    null = dict(raw, train={"block": {**raw["train"]["block"], "freeze": None}})
    texts = [pd.slices(r, parse_params(r).top) for r in (absent, empty, null)]
    assert texts[0] == texts[1] == texts[2]


def test_dvc_sets_a_key_of_an_absent_model_block(tmp_path: Path) -> None:
    """`dvc exp run -S '+train.peg.rbf.ridge=...'` on a model without a block."""
    from dvc.utils.hydra import apply_overrides

    from koopcli.params import load_params

    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    before = pd.slices(*_raw_top(tmp_path / "params.yaml"))
    apply_overrides(tmp_path / "params.yaml", ["+train.peg.rbf.ridge=1e-08"])
    assert load_params(tmp_path / "params.yaml").model_config_for("peg", "rbf").ridge == 1e-8
    after = pd.slices(*_raw_top(tmp_path / "params.yaml"))
    assert {n for n in before if before[n] != after[n]} == {
        "train-peg-rbf.json", "train-peg-rbf_ms.json", "evaluate-peg.json", "report.json"}


def _raw_top(path: Path):
    from koopcli.params import load_raw

    raw = load_raw(path)
    return raw, parse_params(raw).top
