"""The params slices DVC's stages depend on (``koop digest-params``, ``data/params/<stage>.json``):
each holds exactly the keys its stage reads, so a params change reruns the stages it touches."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from koopcli.cli import app
from koopcli.params import parse_params
from koopcli.stages import params_digest as pd

from .conftest import DVC_BIN

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ("params.yaml", "ci/smoke-params.yaml")
DVC = DVC_BIN
runner = CliRunner()


def texts_of(text: str) -> dict[str, str]:
    """The slices ``koop digest-params`` writes for a params file of ``text``."""
    raw = yaml.safe_load(text)
    return pd.slices(raw, parse_params(raw).top)


def changed_by(old: str, new: str) -> set[str]:
    """The stages (slice names) whose slice differs between params texts ``old``, ``new``."""
    before, after = texts_of(old), texts_of(new)
    assert set(before) == set(after)
    return {name.removesuffix(".json") for name in before if before[name] != after[name]}


SHIPPED_TEXT = (ROOT / "params.yaml").read_text()


def edited(old: str, new: str, text: str = SHIPPED_TEXT) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def test_a_model_setting_reruns_its_fit_its_evaluation_and_the_report() -> None:
    new = edited("      max_epochs: 40         # a cap: early stopping on the refitted model",
                 "      max_epochs: 12         # a cap: early stopping on the refitted model")
    assert changed_by(SHIPPED_TEXT, new) == {"train-peg-dkn", "train-peg-dkn_ms", "evaluate-peg",
                                             "report"}


def test_a_base_block_reruns_its_refinements_too() -> None:
    new = edited("    stride: 5                # model step 0.5 ms\n",
                 "    stride: 5                # model step 0.5 ms\n    poly: {degree: 2}\n")
    assert changed_by(SHIPPED_TEXT, new) == {
        "train-peg-poly", "train-peg-poly_ms", "evaluate-peg", "report"}


def test_physics_set_once_reaches_every_variant_that_merges_it() -> None:
    """``peg_u`` merges ``peg`` (``<<: *peg``): the contact stiffness is one line, and a
    change of it reruns both entries' simulations and both controls that simulate peg_u
    (the insertion in flight and the one decided in contact)."""
    new = edited("    stiffness: 1.0e6         # contact spring k, N/m",
                 "    stiffness: 2.0e6         # contact spring k, N/m")
    assert changed_by(SHIPPED_TEXT, new) == {"simulate-peg", "simulate-peg_u", "control-peg_u",
                                             "control-peg_u_contact"}


def test_a_control_block_reruns_only_its_own_stage() -> None:
    """Issue 31: two control blocks on one entry are two stages, each on its own slice."""
    new = edited("    tilt_tol_deg: 1.0", "    tilt_tol_deg: 0.5")
    assert changed_by(SHIPPED_TEXT, new) == {"control-peg_u_contact", "report"}
    raw = yaml.safe_load(SHIPPED_TEXT)
    texts = pd.slices(raw, parse_params(raw).top)
    contact = json.loads(texts["control-peg_u_contact.json"])["params"]
    assert contact["control.peg_u_contact"]["entry"] == "peg_u"
    assert "simulate.peg_u" in contact and "control.peg_u" not in contact


def test_an_rbf_setting_reruns_only_its_clustering() -> None:
    """The fit reads the RBF set's artefact (a data dependency), not the key."""
    new = edited("rbf: {n_centers: 250, eps: 0.5, placement: kmeans, replicates: 3}",
                 "rbf: {n_centers: 250, eps: 0.7, placement: kmeans, replicates: 3}")
    assert changed_by(SHIPPED_TEXT, new) == {"cluster-rbf-peg-rbf"}


def test_the_seed_reruns_everything_and_a_comment_nothing() -> None:
    every = set(pd.stage_instances(parse_params(yaml.safe_load(SHIPPED_TEXT)).top))
    assert changed_by(SHIPPED_TEXT, edited("seed: 0  ", "seed: 1  ")) == every
    assert changed_by(SHIPPED_TEXT, SHIPPED_TEXT.replace("# m, kg", "# kg")) == set()


def test_a_key_added_by_a_sweep_reaches_its_stage() -> None:
    """``-S '+train.peg.knn.k=3'`` writes a key the file left to its code default."""
    new = edited("    stride: 5                # model step 0.5 ms\n",
                 "    stride: 5                # model step 0.5 ms\n    knn: {k: 3}\n")
    assert changed_by(SHIPPED_TEXT, new) == {"train-peg-knn", "evaluate-peg", "report"}


def test_a_section_left_to_its_defaults_is_absent_from_the_slice() -> None:
    raw = yaml.safe_load(SHIPPED_TEXT)
    del raw["evaluate"]
    texts = pd.slices(raw, parse_params(raw).top)
    assert "evaluate" not in json.loads(texts["evaluate-peg.json"])["params"]
    assert "train.peg" in json.loads(texts["evaluate-peg.json"])["params"]


@pytest.mark.parametrize("params_file", SHIPPED)
def test_every_key_a_shipped_stage_reads_is_written_out(params_file: str) -> None:
    """The shipped params files state every key their stages read (no slice relies on a
    key being absent; a model block left out slices as ``{}``), and each slice holds only
    its stage's keys."""
    raw = yaml.safe_load((ROOT / params_file).read_text())
    top = parse_params(raw, params_file).top
    raw = pd.normalised(raw, top)
    for name, (kind, fields) in pd.stage_instances(top).items():
        expected = {t.format(**fields) for t in pd.STAGE_KEYS[kind]}
        assert set(pd.slice_of(raw, kind, fields)) == expected, (params_file, name)


def test_no_stage_reads_a_device_key() -> None:
    """Where a deep fit runs (``device``) lives only inside its model's block."""
    for kind, keys in pd.STAGE_KEYS.items():
        assert not [k for k in keys if "device" in k.split(".")], kind


def test_digest_params_writes_one_slice_per_stage_and_rewrites_it_identically(
        tmp_path: Path) -> None:
    args = ["digest-params", "--params", str(ROOT / "params.yaml"), "--data-dir", str(tmp_path)]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    out = tmp_path / "params"
    texts = {p.name: p.read_text() for p in out.iterdir()}
    assert texts == texts_of(SHIPPED_TEXT)
    # one slice per stage of the shipped study: 4 entries x (simulate, 4 RBF sets and their
    # fits, 7 models without an RBF set, 5 multi-step fits, evaluate), 5 bilinear fits on
    # each of the 2 input entries, 3 control stages (2 on peg_u), the report
    assert len(texts) == 4 * (1 + 2 * 4 + 7 + 5 + 1) + 5 * 2 + 3 + 1
    assert f"the params of {len(texts)} stages" in first.output
    dkn = json.loads(texts["train-peg-dkn.json"])
    assert dkn["stage"] == "train-peg-dkn"
    assert dkn["params"]["train.peg.dkn"]["max_epochs"] == 40
    assert runner.invoke(app, args).exit_code == 0
    assert {p.name: p.read_text() for p in out.iterdir()} == texts
    assert not list(tmp_path.glob(".params.*"))             # no temporary sibling left


def test_bad_params_are_one_error_and_the_slices_stay(tmp_path: Path) -> None:
    good = tmp_path / "params.yaml"
    good.write_text(SHIPPED_TEXT)
    args = ["digest-params", "--params", str(good), "--data-dir", str(tmp_path)]
    assert runner.invoke(app, args).exit_code == 0
    before = {p.name: p.read_bytes() for p in (tmp_path / "params").iterdir()}
    good.write_text(edited("  horizons: [10, 50, 100, 200]", "  horizons: [10, -5]"))
    bad = runner.invoke(app, args)
    assert bad.exit_code == 2
    lines = bad.output.strip().splitlines()
    assert lines and all(line.startswith("error: ") for line in lines), bad.output
    assert "evaluate: horizons" in bad.output and "Traceback" not in bad.output
    assert {p.name: p.read_bytes() for p in (tmp_path / "params").iterdir()} == before


def _dvc(args: list[str], cwd: Path) -> str:
    done = subprocess.run([DVC, *args], cwd=cwd, capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def _ran(log: str) -> set[str]:
    return {line.split("'")[1] for line in log.splitlines() if line.startswith("Running stage")}


@pytest.mark.skipif(not Path(DVC).exists(), reason="needs dvc")
def test_dvc_reruns_only_the_stage_whose_keys_changed(tmp_path: Path) -> None:
    """Through DVC itself: the ``params`` stage tracks the whole file; a stage that depends
    on its slice reruns when one of its keys changes, and not for another stage's key."""
    study = tmp_path / "study"
    study.mkdir()
    (study / "params.yaml").write_text(SHIPPED_TEXT)
    stage: dict[str, Any] = {
        "params": {"cmd": f"{sys.executable} -m koopcli digest-params",
                   "params": [{"params.yaml": None}], "outs": ["data/params"]}}
    for name, key in (("dkn", "train-peg-dkn"), ("sim", "simulate-block")):
        stage[name] = {"cmd": f"{sys.executable} -c \"open('{name}.txt', 'w').write('x')\"",
                       "deps": [f"data/params/{key}.json"], "outs": [f"{name}.txt"]}
    (study / "dvc.yaml").write_text(yaml.safe_dump({"stages": stage}))
    _dvc(["init", "--no-scm", "-q"], study)
    _dvc(["config", "core.analytics", "false"], study)
    assert _ran(_dvc(["repro"], study)) == {"params", "dkn", "sim"}
    (study / "params.yaml").write_text(edited(
        "      max_epochs: 40         # a cap: early stopping on the refitted model",
        "      max_epochs: 12         # a cap: early stopping on the refitted model"))
    assert _ran(_dvc(["repro"], study)) == {"params", "dkn"}
    assert _ran(_dvc(["repro"], study)) == set()
