"""The structure of dvc.yaml, read as YAML (no DVC run): what each stage declares matches
what its command reads and writes."""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from koopcli.io import artefacts as a
from koopcli.models import MODELS, bilinear_name, multistep_name
from koopcli.params import parse_params
from koopcli.stages import code_digest as cd
from koopcli.stages import params_digest as pd
from koopcli.systems import MODULES

from .conftest import DVC_BIN

ROOT = Path(__file__).resolve().parents[1]
DVC = yaml.safe_load((ROOT / "dvc.yaml").read_text())
STAGES: dict[str, dict[str, Any]] = DVC["stages"]
PARAMS = yaml.safe_load((ROOT / "params.yaml").read_text())


def body(stage: dict[str, Any]) -> dict[str, Any]:
    """The stage template (``do`` of a foreach stage, else the stage itself)."""
    return stage.get("do", stage)


def paths(entries: list) -> list[str]:
    """Paths of deps/outs/plots/metrics lists (entries may be ``{path: options}``)."""
    return [next(iter(e)) if isinstance(e, dict) else e for e in entries or []]


def params_keys(stage: dict[str, Any]) -> list[str]:
    keys = []
    for entry in body(stage).get("params", []):
        keys += [entry] if isinstance(entry, str) else [k for v in entry.values() for k in v]
    return keys


def substitute(text: str, values: dict[str, str], params: dict[str, Any] | None = None) -> str:
    """``${...}`` filled from the instance's ``values``, else from params (a dotted key)."""
    params = PARAMS if params is None else params

    def one(match: re.Match) -> str:
        name = match.group(1)
        if name in values:
            return values[name]
        try:
            return str(substitute_ref(match.group(0), params))
        except (KeyError, TypeError, AssertionError):
            raise KeyError(f"no value for ${{{name}}} in {text!r}") from None

    return re.sub(r"\$\{([^}]+)\}", one, text)


def instances(name: str, params: dict[str, Any] = PARAMS) -> list[dict[str, str]]:
    """The substitution values of each instance a stage expands to under ``params``."""
    stage = STAGES[name]
    if "foreach" in stage:
        over = substitute_ref(stage["foreach"], params)
        assert isinstance(over, dict), f"{name}: foreach over {stage['foreach']}"
        return [{"key": k, "item": v,  # a mapping item's own keys: ${item.entry}
                 **({f"item.{a}": str(b) for a, b in v.items()} if isinstance(v, dict) else {})}
                for k, v in over.items()]
    if "matrix" in stage:
        axes = {axis: substitute_ref(ref, params) for axis, ref in stage["matrix"].items()}
        combos = itertools.product(*(list(v) for v in axes.values()))  # dict: its keys
        return [
            {f"item.{axis}": v for axis, v in zip(axes, combo, strict=True)} for combo in combos
        ]
    return [{}]


def substitute_ref(ref: Any, params: dict[str, Any]) -> Any:
    match = re.fullmatch(r"\$\{([\w.]+)\}", str(ref))
    assert match, ref
    value: Any = params
    for part in match.group(1).split("."):
        assert isinstance(value, dict) and part in value, \
            f"dvc.yaml uses {ref}, which the params file lacks (DVC stops on it)"
        value = value[part]
    return value


def expanded(name: str, field: str, params: dict[str, Any] = PARAMS) -> list[list[str]]:
    template = body(STAGES[name])
    return [
        [substitute(p, values, params) for p in paths(template.get(field, []))]
        for values in instances(name, params)
    ]


def test_stage_names() -> None:
    assert set(STAGES) == {
        "code", "params", "simulate", "cluster-rbf", "train-rbf", "train", "train-ms", "train-bl",
        "evaluate", "control", "report"
    }


def stage_instance_names(params: dict[str, Any] = PARAMS) -> set[str]:
    """The names DVC gives the expanded stages: ``name@key`` of a foreach, ``name@a-b`` of
    a matrix, ``name`` of a plain stage."""
    names = set()
    for name, stage in STAGES.items():
        for values in instances(name, params):
            if "foreach" in stage:
                names.add(f"{name}@{values['key']}")
            elif "matrix" in stage:
                names.add(f"{name}@" + "-".join(str(v) for v in values.values()))
            else:
                names.add(name)
    return names


def test_the_lock_holds_exactly_the_stages_of_the_pipeline() -> None:
    lock = yaml.safe_load((ROOT / "dvc.lock").read_text())
    locked = set(lock["stages"])
    expected = stage_instance_names()
    assert not locked - expected, f"dvc.lock keeps stages dvc.yaml no longer has: "\
        f"{sorted(locked - expected)}; run `python ci/prune_lock.py`"
    assert not expected - locked, f"dvc.lock lacks {sorted(expected - locked)}; run dvc repro"


def test_multistep_stages_depend_on_their_base_model() -> None:
    for deps, outs in zip(expanded("train-ms", "deps"), expanded("train-ms", "outs"),
                          strict=True):
        (out,) = outs
        base = out.replace("_ms.zarr", ".zarr")
        assert base in deps and out.endswith("_ms.zarr")


def test_train_without_rbf_has_no_rbf_dependency() -> None:
    stage = STAGES["train"]
    assert stage["matrix"]["model"] == "${models}"
    assert not [d for d in paths(stage["deps"]) if "/rbf/" in d]
    top = parse_params(PARAMS).top
    for name, (kind, fields) in pd.stage_instances(top).items():
        if kind == "train" and fields["model"] in PARAMS["models"]:
            assert not [k for k in pd.slice_of(PARAMS, kind, fields) if "rbf" in k], name


def test_train_rbf_depends_on_its_own_rbf_set() -> None:
    stage = STAGES["train-rbf"]
    assert stage["matrix"]["model"] == "${rbf_models}"
    assert "data/${item.system}/rbf/${item.model}.zarr" in paths(stage["deps"])
    assert "data/params/train-${item.system}-${item.model}.json" in paths(stage["deps"])
    assert STAGES["cluster-rbf"]["matrix"]["model"] == "${rbf_models}"
    assert paths(STAGES["cluster-rbf"]["outs"]) == ["data/${item.system}/rbf/${item.model}.zarr"]


def test_device_is_only_in_deep_model_blocks() -> None:
    assert "device" not in PARAMS["train"]
    for entry, block in PARAMS["train"].items():
        for model, config in block.items():
            if isinstance(config, dict) and "device" in config:
                assert MODELS[model].uses_torch, f"train.{entry}.{model}.device"


def test_code_is_one_digest_per_stage_and_only_the_code_stage_reads_the_package() -> None:
    """Each stage depends on the digest of its family's code (data/code/<family>.json,
    written by the `code` stage, one per entry for the entry's stages), never on code paths
    itself; every family holds io and params."""
    assert paths(STAGES["code"]["deps"]) == ["koopcli"]
    assert paths(STAGES["code"]["outs"]) == [str(a.code_dir(Path("data")))]
    controls = {name: block["entry"] for name, block in PARAMS["control"].items()}
    families = {name.removesuffix(".json"): json.loads(text)["files"]
                for name, text in cd.texts(ROOT / "koopcli", PARAMS["systems"],
                                           controls).items()}
    for name in set(STAGES) - {"code"}:
        for deps, values in zip(expanded(name, "deps"), instances(name), strict=True):
            assert not [d for d in deps if d.startswith("koopcli")], name
            digests = [d for d in deps if d.startswith("data/code/")]
            assert len(digests) == 1, (name, digests)
            family = Path(digests[0]).stem
            assert family in families, (name, family)
            kind = "train" if name.startswith("train") else name
            entry = values.get("key") or values.get("item.system")
            assert family == (f"{kind}-{entry}" if entry else kind), (name, family)
            assert {"koopcli/io/store.py", "koopcli/params.py"} <= set(families[family])


def test_commands_are_koop_commands_with_real_options() -> None:
    from koopcli.cli import app

    commands = {c.name or c.callback.__name__.replace("_", "-") for c in app.registered_commands}
    for name, stage in STAGES.items():
        cmd = body(stage)["cmd"].split()
        assert cmd[0] == "koop" and cmd[1] in commands, name
        for option in [w for w in cmd if w.startswith("--")]:
            assert option in ("--system", "--model", "--control"), (name, option)


def test_outputs_are_where_the_commands_write() -> None:
    d = Path("data")

    def one(name: str, field: str) -> list[list[str]]:
        return expanded(name, field)

    for (out,), values in zip(one("simulate", "outs"), instances("simulate"), strict=True):
        assert out == str(a.trajectories_path(d, values["key"]))
    for stage in ("train", "train-rbf"):
        for outs, plots, v in zip(
            one(stage, "outs"), one(stage, "plots"), instances(stage), strict=True
        ):
            entry, model = v["item.system"], v["item.model"]
            assert outs == [str(a.model_path(d, entry, model))]
            assert plots == [str(a.history_path(d, entry, model))]
    for (out,), v in zip(one("cluster-rbf", "outs"), instances("cluster-rbf"), strict=True):
        assert out == str(a.rbf_path(d, v["item.system"], v["item.model"]))
    for outs, metrics, plots, v in zip(
        one("evaluate", "outs"),
        one("evaluate", "metrics"),
        one("evaluate", "plots"),
        instances("evaluate"),
        strict=True,
    ):
        entry = v["key"]
        assert outs == [str(a.eval_path(d, entry))]
        assert metrics == [str(a.metrics_path(d, entry))]
        assert plots == [str(a.plots_path(d, entry, "m").parent)]
    for outs, metrics, deps, v in zip(one("control", "outs"), one("control", "metrics"),
                                      one("control", "deps"), instances("control"),
                                      strict=True):
        name, entry = v["key"], v["item.entry"]  # outputs by block name, inputs by its entry
        assert outs == [str(a.control_dir(d, name))]
        assert metrics == [str(a.control_metrics_path(d, name))]
        assert {str(a.trajectories_path(d, entry)), str(d / entry / "models")} <= set(deps)


def test_two_control_blocks_run_on_one_entry() -> None:
    """The shipped study runs the peg's insertion in flight and decided in contact, both on
    peg_u: two control stages, each writing under its own name."""
    names = [v["key"] for v in instances("control")]
    entries = [v["item.entry"] for v in instances("control")]
    assert "peg_u" in names and "peg_u_contact" in names
    assert entries.count("peg_u") == 2
    assert PARAMS["control"]["peg_u_contact"]["task"] == "peg_contact"


def test_the_stages_cover_the_study() -> None:
    n_entries = len(PARAMS["systems"])
    assert len(instances("simulate")) == len(instances("evaluate")) == n_entries
    assert len(instances("train")) == n_entries * len(PARAMS["models"])
    assert len(instances("train-rbf")) == n_entries * len(PARAMS["rbf_models"])
    assert len(instances("cluster-rbf")) == n_entries * len(PARAMS["rbf_models"])
    assert len(instances("train-ms")) == n_entries * len(PARAMS["multistep"])


def test_data_dependencies_are_outputs_of_other_stages() -> None:
    outs = {p for name in STAGES for group in expanded(name, "outs") for p in group}
    outs |= {p for name in STAGES for group in expanded(name, "plots") for p in group}
    for name in STAGES:
        for deps in expanded(name, "deps"):
            for dep in deps:
                if dep.startswith("data/") or dep == "data":
                    assert (
                        dep == "data" or dep in outs or any(o.startswith(dep + "/") for o in outs)
                        or any(dep.startswith(o + "/") for o in outs)
                    ), (name, dep)


def test_params_is_one_slice_per_stage_and_only_the_params_stage_reads_params_yaml() -> None:
    """The `params` stage tracks the whole params file and writes data/params/<stage>.json;
    every other stage declares no params and depends on exactly its own slice."""
    stage = STAGES["params"]
    assert stage["params"] == [{"params.yaml": None}]
    assert paths(stage["deps"]) == ["data/code/params.json"]
    assert paths(stage["outs"]) == [str(a.params_dir(Path("data")))]
    assert params_keys(STAGES["code"]) == list(cd.PARAMS_KEYS)  # its families' entries


STUDY_FILES = ["params.yaml", "ci/smoke-params.yaml",
               *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "studies").glob("*.yaml"))]


REFINED = {"train-ms": multistep_name, "train-bl": bilinear_name}
"""The stages whose matrix runs over a base model -> the name of the model they train."""


@pytest.mark.parametrize("params_file", STUDY_FILES)
def test_each_stage_depends_on_its_own_slice(params_file: str) -> None:
    params = yaml.safe_load((ROOT / params_file).read_text())
    written = set(pd.stage_instances(parse_params(params, params_file).top))
    used: list[str] = []
    for name in set(STAGES) - {"code", "params"}:
        assert "params" not in body(STAGES[name]), name
        kind = "train" if name.startswith("train") else name
        for deps, values in zip(expanded(name, "deps", params), instances(name, params),
                                strict=True):
            (slice_dep,) = [d for d in deps if d.startswith("data/params/")]
            stem = Path(slice_dep).stem
            assert stem == kind or stem.startswith(f"{kind}-"), (name, stem)
            model = values.get("item.model") or (
                REFINED[name](values["item.base"]) if "item.base" in values else None)
            assert stem == pd.slice_name(kind, values.get("key") or values.get("item.system"),
                                         model), (name, stem)
            used.append(stem)
    assert sorted(used) == sorted(written), "each slice is read by exactly one stage"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_the_system_stages_of_every_module_have_a_digest(module: str) -> None:
    """The stages of an entry on ``module`` depend on the entry's own family files, which
    take that system's registry entry (and no other system's)."""
    params = {**PARAMS, "systems": {"entry": module}}
    texts = cd.texts(ROOT / "koopcli", {"entry": module})
    for name in ("simulate", "evaluate", "cluster-rbf", "train"):
        for deps in expanded(name, "deps", params):
            (digest,) = [d for d in deps if d.startswith("data/code/")]
            kind = "train" if name.startswith("train") else name
            assert Path(digest).stem == f"{kind}-entry"
            lookups = json.loads(texts[f"{kind}-entry.json"])["lookups"]
            others = {MODULES.ref(m) for m in MODULES} - {MODULES.ref(module)}
            assert MODULES.ref(module) in lookups and not others & set(lookups)


@pytest.mark.skipif(not Path(DVC_BIN).exists(), reason="needs dvc")
@pytest.mark.parametrize("params_file", STUDY_FILES)
def test_dvc_reads_the_pipeline_with_every_shipped_study_file(tmp_path: Path,
                                                             params_file: str) -> None:
    """``cp <study> params.yaml && dvc repro`` (README) needs every list dvc.yaml loops over;
    DVC's own stage list is the one these tests expand."""
    shutil.copy(ROOT / "dvc.yaml", tmp_path / "dvc.yaml")
    shutil.copy(ROOT / params_file, tmp_path / "params.yaml")
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    for args in (["init", "--no-scm", "-q"], ["stage", "list"]):
        done = subprocess.run([DVC_BIN, *args], cwd=tmp_path, capture_output=True, text=True,
                              timeout=120, check=False, env=env)
        assert done.returncode == 0, (params_file, done.stderr[-600:])
    listed = {line.split()[0] for line in done.stdout.splitlines() if line.strip()}
    params = yaml.safe_load((ROOT / params_file).read_text())
    assert listed == stage_instance_names(params)
