"""``koop status``: after a params or a code edit, the stages the next ``dvc repro`` runs and
why, before it runs (issue 32; issue 33: the digest stages hid this from ``dvc status``).

A tiny DVC study of the block is built in a folder of its own with a copy of the package
(the code stage digests the ``koopcli/`` of the repository it runs in and refuses another),
reproduced once; then each edit is previewed by ``koop status`` and ``dvc repro`` must run
exactly the stages it named.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from koopcli.stages import status

from .conftest import DVC_BIN

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "DVC_NO_ANALYTICS": "1"}

STUDY = {
    "seed": 0, "systems": {"block": "block"}, "models": ["freeze", "dmd"],
    "rbf_models": ["rbf"], "multistep": ["rbf"], "bilinear": {"entries": [], "bases": []},
    "control": {},
    "simulate": {"block": {"n_train": 8, "n_val": 3, "duration": 0.5, "dt": 0.01}},
    "cluster_rbf": {"block": {"rbf": {"n_centers": 8, "eps": 0.6, "placement": "kmeans",
                                      "kmeans_n_init": 1}}},
    "train": {"block": {"stride": 1, "rbf_ms": {"max_iters": 2, "n_drops": 4}}},
    "evaluate": {"horizons": [5, 10], "n_boot": 100,
                 "measured": {"horizons": [2, 5], "starts_per_drop": 2}},
    "report": {"n_examples": 1},
}


def _run(args: list[str], cwd: Path) -> str:
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=600,
                          check=False, env=ENV)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


def koop_status(study: Path) -> dict[str, list[str]]:
    """The stages ``koop status`` lists in ``study`` -> their reasons."""
    out = _run([sys.executable, "-m", "koopcli", "status"], study)
    listed: dict[str, list[str]] = {}
    for line in out.splitlines()[1:]:
        if line.startswith("  ") and line[2] != " ":
            stage, _, reason = line[2:].partition(" ")
            listed[stage] = [reason.strip()]
        elif line.strip() and listed:
            listed[list(listed)[-1]].append(line.strip())
    return listed


def repro(study: Path) -> set[str]:
    log = _run([DVC_BIN, "repro"], study)
    return {line.split("'")[1] for line in log.splitlines() if line.startswith("Running stage")}


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not Path(DVC_BIN).exists():
        pytest.skip("needs dvc")
    folder = tmp_path_factory.mktemp("dvc_study")
    shutil.copytree(ROOT / "koopcli", folder / "koopcli",
                    ignore=shutil.ignore_patterns("__pycache__"))
    pipeline = (ROOT / "dvc.yaml").read_text().replace(
        "cmd: koop ", f"cmd: {sys.executable} -m koopcli ")   # the copy, not the install
    (folder / "dvc.yaml").write_text(pipeline)
    (folder / "params.yaml").write_text(yaml.safe_dump(STUDY))
    (folder / ".dvcignore").write_text("data/**/timing\n__pycache__\n")
    _run([DVC_BIN, "init", "--no-scm", "-q"], folder)
    repro(folder)
    assert koop_status(folder) == {}
    return folder


def test_a_params_edit_names_the_key_and_every_stage_it_reruns(study: Path) -> None:
    text = (study / "params.yaml").read_text()
    (study / "params.yaml").write_text(text.replace("eps: 0.6", "eps: 0.7"))
    listed = koop_status(study)
    assert set(listed) == {"params", "cluster-rbf@block-rbf", "train-rbf@block-rbf",
                           "train-ms@block-rbf", "evaluate@block", "report"}
    assert listed["cluster-rbf@block-rbf"] == ["params: cluster_rbf.block.rbf.eps"]
    assert listed["train-ms@block-rbf"] == ["upstream: train-rbf@block-rbf reruns"]
    assert repro(study) == set(listed)
    assert koop_status(study) == {}


def test_a_code_edit_names_the_file_and_every_stage_it_reruns(study: Path) -> None:
    poly = study / "koopcli" / "models" / "poly.py"
    poly.write_text(poly.read_text() + "# an edit\n")
    listed = koop_status(study)
    assert "code" in listed and "simulate@block" not in listed
    assert "cluster-rbf@block-rbf" not in listed
    assert listed["train@block-dmd"] == ["code: koopcli/models/poly.py"]
    assert {"train@block-freeze", "train-rbf@block-rbf", "train-ms@block-rbf",
            "evaluate@block", "report"} <= set(listed)
    assert repro(study) == set(listed)
    peg = study / "koopcli" / "systems" / "peg" / "geometry.py"
    peg.write_text(peg.read_text() + "# an edit\n")
    listed = koop_status(study)
    assert "code: koopcli/systems/peg/geometry.py" in listed["params"]
    assert repro(study) == set(listed)
    assert koop_status(study) == {}


def test_reasons_read_the_slices_and_digests(tmp_path: Path) -> None:
    old = '{"params": {"cluster_rbf.block.rbf": {"eps": 0.6, "n_centers": 8}}, "stage": "x"}'
    new = '{"params": {"cluster_rbf.block.rbf": {"eps": 0.7, "n_centers": 8}}, "stage": "x"}'
    assert status.changed_keys(old, new) == ["cluster_rbf.block.rbf.eps"]
    assert status.changed_keys(None, new) == ["cluster_rbf.block.rbf.eps",
                                              "cluster_rbf.block.rbf.n_centers"]
    a = '{"files": {"koopcli/a.py": "sha256:1", "koopcli/b.py": "sha256:2"}}'
    b = '{"files": {"koopcli/a.py": "sha256:1", "koopcli/c.py": "sha256:3"}}'
    assert status.changed_files(a, b) == ["koopcli/b.py", "koopcli/c.py"]
    pipeline = status.Pipeline(
        {"code": (("koopcli",), ("data/code",)), "params": (("data/code/params.json",),
                                                            ("data/params",)),
         "sim": (("data/code/sim.json", "data/params/sim.json"), ("data/sim.zarr",)),
         "fit": (("data/params/fit.json", "data/sim.zarr", "raw.csv"), ("data/fit.zarr",)),
         "other": (("data/params/other.json",), ("data/other.zarr",))},
        {"fit": ["raw.csv: modified (changed deps)"]})
    (tmp_path / "data" / "params").mkdir(parents=True)
    (tmp_path / "data" / "params" / "sim.json").write_text(old)
    (tmp_path / "data" / "params" / "other.json").write_text(old)
    reruns = status.plan(tmp_path, tmp_path / "params.yaml", pipeline,
                         slices={"sim.json": new, "other.json": old}, digests={})
    assert {r.stage: r.reasons for r in reruns} == {
        "sim": ["params: cluster_rbf.block.rbf.eps"],
        "fit": ["upstream: sim reruns", "dvc status: raw.csv: modified (changed deps)"]}
    assert "would rerun 2 stage(s)" in status.describe(reruns)
    assert status.describe([]).startswith("up to date")
