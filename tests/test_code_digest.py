"""The code digests DVC's stages depend on (``koop digest-code``, ``data/code/<family>.json``):
measured from the source (imports anywhere, lazy exports, registry lookups), byte-stable,
of the folder DVC watches, and covering every module a stage loads when it runs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from koopcli.errors import KoopError
from koopcli.stages import code_digest as cd
from koopcli.stages.imports import Package, closure

from .conftest import Study, koop, tiny_params_dict, write_params

ROOT = Path(__file__).resolve().parents[1]


def toy(tmp_path: Path, files: dict[str, str]) -> Package:
    root = tmp_path / "koopcli"
    for rel, text in {"__init__.py": "", **files}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(textwrap.dedent(text))
    return Package(root)


def test_imports_inside_functions_and_relative_ones_are_edges(tmp_path: Path) -> None:
    pkg = toy(tmp_path, {
        "a.py": "def f():\n    from koopcli import b\n    from . import c\n",
        "b.py": "import koopcli.sub.d\n", "c.py": "", "sub/__init__.py": "",
        "sub/d.py": "from .e import x\n", "sub/e.py": "x = 1\n", "lonely.py": "",
    })
    assert closure(pkg, ["koopcli.a"]) == {"koopcli", "koopcli.a", "koopcli.b", "koopcli.c",
                                           "koopcli.sub", "koopcli.sub.d", "koopcli.sub.e"}


def test_type_checking_imports_are_no_edge_and_lazy_exports_are(tmp_path: Path) -> None:
    pkg = toy(tmp_path, {
        "pkg/__init__.py": """
            from typing import TYPE_CHECKING
            import importlib
            if TYPE_CHECKING:
                from koopcli.pkg.heavy import Heavy
                from koopcli.pkg.light import Light
            def __getattr__(name):
                return getattr(importlib.import_module(f"koopcli.pkg.{name.lower()}"), name)
            """,
        "pkg/heavy.py": "", "pkg/light.py": "", "pkg/other.py": "",
        "user.py": "from koopcli.pkg import Light\n",
        "anyname.py": "from koopcli.pkg import Unknown\n",
        "plain.py": "import koopcli.pkg\n",
    })
    assert closure(pkg, ["koopcli.user"]) == {"koopcli", "koopcli.pkg", "koopcli.pkg.light",
                                              "koopcli.user"}
    assert closure(pkg, ["koopcli.plain"]) == {"koopcli", "koopcli.pkg", "koopcli.plain"}
    # a name the TYPE_CHECKING block does not place: whatever __getattr__ may import
    assert {"koopcli.pkg.heavy", "koopcli.pkg.light", "koopcli.pkg.other"} <= closure(
        pkg, ["koopcli.anyname"])


def test_registry_references_are_found_however_they_are_spelled(tmp_path: Path) -> None:
    pkg = toy(tmp_path, {
        "reg.py": """
            _M = "koopcli.impl."
            _A = _M + "a:A"
            REG = Registry({"a": _A, "b": f"{_M}b:B", "c": "koopcli.impl.c:C",
                            "d": Spec(_M + "d:D", colour="red")})
            """,
        "impl/__init__.py": "", "impl/a.py": "", "impl/b.py": "", "impl/c.py": "",
        "impl/d.py": "", "impl/e.py": "",
        "dyn.py": "import importlib\ndef f(n):\n    importlib.import_module('koopcli.impl.' + n)\n",
    })
    reg = pkg.modules["koopcli.reg"].registries["REG"]
    assert reg == {"a": {"koopcli.impl.a:A"}, "b": {"koopcli.impl.b:B"},
                   "c": {"koopcli.impl.c:C"}, "d": {"koopcli.impl.d:D"}}
    # a registry nobody picks is followed whole where its module is imported ...
    assert {f"koopcli.impl.{x}" for x in "abcd"} <= closure(pkg, ["koopcli.reg"])
    assert "koopcli.impl.e" not in closure(pkg, ["koopcli.reg"])
    # ... a picked one only where it is looked up
    picked = closure(pkg, ["koopcli.reg"], ["koopcli.impl.b:B"], ["koopcli.reg:REG"])
    assert picked == {"koopcli", "koopcli.reg", "koopcli.impl", "koopcli.impl.b"}
    # a computed name after a package prefix: every module below it
    assert {f"koopcli.impl.{x}" for x in "abcde"} <= closure(pkg, ["koopcli.dyn"])


def test_a_digest_changes_with_one_byte_and_ignores_other_code(tmp_path: Path) -> None:
    pkg = toy(tmp_path, {"a.py": "import koopcli.b\n", "b.py": "x = 1\n", "c.py": "y = 2\n"})
    files = [pkg.modules[m].path for m in sorted(closure(pkg, ["koopcli.a"]))]
    before = cd.digest(pkg.root, files)
    assert sorted(before) == ["koopcli/__init__.py", "koopcli/a.py", "koopcli/b.py"]
    (pkg.root / "c.py").write_text("y = 3\n")
    assert cd.digest(pkg.root, files) == before
    (pkg.root / "b.py").write_text("x = 2\n")
    after = cd.digest(pkg.root, files)
    assert [f for f in before if before[f] != after[f]] == ["koopcli/b.py"]


SYSTEMS = {"block": "block", "block_u": "block", "peg": "peg", "osc": "recorded"}
CONTROLS = {"block_u": "block_u", "peg": "peg", "peg_contact": "peg"}
"""Control blocks -> the entry each names (two on the peg)."""


@pytest.fixture(scope="module")
def shipped() -> dict[str, dict]:
    return {name: json.loads(text) for name, text in cd.texts(ROOT / "koopcli", SYSTEMS,
                                                               CONTROLS).items()}


def test_families_are_per_entry_and_take_their_own_system(shipped: dict[str, dict]) -> None:
    kinds = [*cd.ENTRY_KINDS]
    assert set(shipped) == {f"{k}-{e}.json" for k in kinds for e in SYSTEMS} | {
        f"control-{c}.json" for c in CONTROLS} | {"params.json", "report.json"}
    block, peg = shipped["simulate-block.json"], shipped["simulate-peg.json"]
    assert block["lookups"] == ["koopcli.systems.block:SlidingBlock"]
    assert peg["lookups"] == ["koopcli.systems.peg.system:Peg"]
    assert "koopcli/stages/simulate.py" in block["files"]
    assert "koopcli/stages/record_import.py" in block["files"]   # a function-level import
    train = shipped["train-block.json"]["files"]
    assert "koopcli/models/edmd.py" in train and "koopcli/models/dkn.py" in train
    assert not [f for f in train if f.startswith("koopcli/report/")]
    assert not [f for f in block["files"] if f.startswith("koopcli/models/")
                and f not in ("koopcli/models/__init__.py", "koopcli/models/base.py")]
    assert "koopcli/cli.py" not in shipped["report.json"]["files"]
    for text in shipped.values():
        assert not set(cd.PLUMBING) & set(text["files"])


def test_control_families_are_per_block_and_take_their_entrys_tasks(
        shipped: dict[str, dict]) -> None:
    """Issue 31: a control family per control block (two on one entry), each with the tasks
    of its entry's system only."""
    block, peg = shipped["control-block_u.json"], shipped["control-peg_contact.json"]
    assert "koopcli.systems.block.tracking:TrackingTask" in block["lookups"]
    assert not [r for r in block["lookups"] if "systems.peg" in r]
    assert {"koopcli.systems.peg.insertion:InsertionTask",
            "koopcli.systems.peg.contact_task:ContactTask"} <= set(peg["lookups"])
    assert not [r for r in peg["lookups"] if "systems.block" in r]
    assert shipped["control-peg.json"] == {**peg, "family": "control-peg"}
    assert "koopcli/systems/peg/contact_task.py" in peg["files"]
    assert "koopcli/stages/control.py" in peg["files"]
    assert cd.study_controls(ROOT / "params.yaml")["peg_u_contact"] == "peg_u"


def test_the_params_family_holds_the_declarations_it_reads(shipped: dict[str, dict]) -> None:
    files = shipped["params.json"]["files"]
    for module in ("train", "cluster_rbf", "simulate", "evaluate", "report", "control"):
        assert f"koopcli/stages/{module}.py" in files


def test_every_lookup_names_a_registry_and_every_registry_is_looked_up() -> None:
    """A registry the table does not name would be followed whole wherever its module is
    imported: a new one must say which params section looks it up."""
    pkg = Package(ROOT / "koopcli")
    named = {ref for refs in cd.LOOKUPS.values() for ref in refs}
    for ref in named:
        cd._registry(pkg, ref)
    found = {f"{m.name}:{r}" for m in pkg.modules.values() for r in m.registries}
    assert found - named == {"koopcli.stages.code_digest:LOOKUPS"}


def test_digest_code_is_byte_stable_and_refuses_another_package(tmp_path: Path,
                                                                monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    params = write_params(tmp_path / "p.yaml", tiny_params_dict())
    args = ["digest-code", "--params", params, "--data-dir", tmp_path]
    assert koop(*args).exit_code == 0
    out = tmp_path / "code"
    texts = {p.name: p.read_bytes() for p in out.iterdir()}
    assert sorted(texts) == sorted([*(f"{k}-block.json" for k in cd.ENTRY_KINDS),
                                    "params.json", "report.json"])
    (out / "stale.json").write_text("{}")                 # replaced, not merged
    assert koop(*args).exit_code == 0
    assert {p.name: p.read_bytes() for p in out.iterdir()} == texts
    assert not list(tmp_path.glob(".code.*"))
    elsewhere = tmp_path / "clone"
    shutil.copytree(ROOT / "koopcli", elsewhere / "koopcli",
                    ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.chdir(elsewhere)
    refused = koop(*args)
    assert refused.exit_code == 2 and "not" in refused.stderr and "folder DVC watches" in (
        refused.stderr)
    with pytest.raises(KoopError, match="no koopcli/ folder"):
        cd.package_root(tmp_path / "nowhere")


def test_no_system_needs_a_folder_named_after_its_key(tmp_path: Path) -> None:
    """The system of an entry is its registry reference, wherever the class lives."""
    pkg = Package(ROOT / "koopcli")
    assert cd.lookups(pkg, ["systems.x"], "recorded") == {
        "koopcli.systems.recorded:Recorded"}
    assert cd.lookups(pkg, ["systems.x"], "peg") == {"koopcli.systems.peg.system:Peg"}


# --- what a stage loads when it runs is in its family's digest -------------------------

_RUN = {
    "simulate": "from koopcli.stages import simulate as s\n"
                "s.run(load('simulate', 'block'), 'block', data / 'sim.zarr')",
    "recorded": "from koopcli.stages import simulate as s\n"
                "s.run(load('simulate', 'osc', params=rec), 'osc', data / 'osc.zarr')",
    "cluster-rbf": "from koopcli.stages import cluster_rbf as s\n"
                   "s.run(load('cluster-rbf', 'block', 'rbf'), 'block', 'rbf', traj, "
                   "data / 'rbf.zarr')",
    "train": "from koopcli.stages import train as s\n"
             "for m in ('freeze', 'dmd', 'knn', 'poly', 'dkn'):\n"
             "    s.run(load('train', 'block', m, deep), 'block', m, traj, None, "
             "data / (m + '.zarr'))\n"
             "s.run(load('train', 'block', 'rbf'), 'block', 'rbf', traj, "
             "data / 'block' / 'rbf' / 'rbf.zarr', data / 'r.zarr')",
    "evaluate": "from koopcli.stages import evaluate as s\n"
                "s.run(load('evaluate', 'block'), 'block', data, traj, data / 'e.zarr', "
                "data / 'm.json')",
    "report": "from koopcli.stages import report as s\n"
              "s.run(load('report'), data, data / 'reports')",
    "params": "from koopcli.stages import params_digest as s\n"
              "s.run(params, data / 'slices')",
}
_PROBE = """
import json, sys
from pathlib import Path
from koopcli.stages import contract
params, rec, data = Path({params!r}), Path({rec!r}), Path({data!r})
deep = Path({deep!r})
traj = data / 'block' / 'trajectories.zarr'
def load(kind, entry=None, model=None, params=params):
    return contract.load(kind, params, entry, model)
{run}
print(json.dumps(sorted(m.__file__ for n, m in list(sys.modules.items())
                        if n.startswith('koopcli') and getattr(m, '__file__', None))))
"""


def _recorded_study(tmp_path: Path) -> Path:
    import numpy as np

    folder = tmp_path / "rec"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(6):
        rows = ["t [s],q [m]"] + [f"{k * 0.01},{float(v)!r}" for k, v in enumerate(
            rng.normal(size=21).cumsum())]
        (folder / f"r{i}.csv").write_text("\n".join(rows) + "\n")
    raw = tiny_params_dict()
    raw["systems"] = {"osc": "recorded"}
    raw["simulate"] = {"osc": {"path": str(folder), "states": ["q"], "units": ["m"],
                               "val_every": 3}}
    raw["cluster_rbf"] = {"osc": raw["cluster_rbf"]["block"]}
    raw["train"] = {"osc": raw["train"]["block"]}
    return write_params(tmp_path / "rec.yaml", raw)


def test_every_module_a_stage_loads_is_in_its_family(tiny_study: Study, tmp_path: Path
                                                     ) -> None:
    """Each stage runs in a fresh interpreter, in process, on the tiny study (the train
    stage fits a deep model too, whose modules load inside functions); every koopcli module
    in ``sys.modules`` afterwards is in the digest of its family (or plumbing)."""
    data = tmp_path / "data"
    shutil.copytree(tiny_study.data, data)
    raw = tiny_params_dict()
    raw["models"].append("dkn")
    raw["train"]["block"]["dkn"] = {"n_observables": 3, "hidden_widths": [4], "k": 2,
                                    "max_epochs": 1, "windows_per_epoch": 8,
                                    "batch_size": 4, "device": "cpu"}
    deep = write_params(tmp_path / "deep.yaml", raw)
    params = shutil.copy(tiny_study.params, tmp_path / "params.yaml")
    rec = _recorded_study(tmp_path)
    running = {kind: subprocess.Popen(
        [sys.executable, "-c", _PROBE.format(params=str(params), rec=str(rec), data=str(data),
                                             deep=str(deep), run=code)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        for kind, code in _RUN.items()}
    digests = {**cd.texts(ROOT / "koopcli", {"block": "block"}),
               **cd.texts(ROOT / "koopcli", {"osc": "recorded"})}
    family = {"simulate": "simulate-block", "recorded": "simulate-osc",
              "cluster-rbf": "cluster-rbf-block", "train": "train-block",
              "evaluate": "evaluate-block", "report": "report", "params": "params"}
    for kind, proc in running.items():
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, (kind, err[-3000:])
        loaded = {Path(f).resolve().relative_to(ROOT).as_posix()
                  for f in json.loads(out.strip().splitlines()[-1])}
        covered = set(json.loads(digests[f"{family[kind]}.json"])["files"])
        missing = sorted(loaded - covered - set(cd.PLUMBING))
        assert not missing, (kind, missing)
        if kind == "train":
            assert any(f.startswith("koopcli/models/deep") for f in loaded)


def test_the_code_stage_reads_the_keys_it_declares() -> None:
    stage = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["code"]
    assert stage["params"] == list(cd.PARAMS_KEYS)
