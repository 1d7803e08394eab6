"""The code digests DVC's stages depend on (``koop digest-code``, ``data/code/<family>.json``):
byte-stable, following each family's files and no other, and covering what a stage imports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from koopcli.cli import app
from koopcli.errors import KoopError
from koopcli.stages import code_digest as cd
from koopcli.systems import MODULES

ROOT = Path(__file__).resolve().parents[1]


def toy_package(tmp_path: Path) -> Path:
    root = tmp_path / "koopcli"
    for rel, text in {"io/store.py": "a = 1\n", "io/__init__.py": "", "params.py": "p = 2\n",
                      "models/edmd.py": "k = 3\n", "report/html.py": "h = 4\n"}.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_a_digest_names_every_file_of_the_paths_and_changes_with_one_byte(tmp_path: Path
                                                                          ) -> None:
    root = toy_package(tmp_path)
    train = ("models", "io", "params.py")
    before = cd.digest(root, train)
    assert sorted(before) == ["koopcli/io/__init__.py", "koopcli/io/store.py",
                              "koopcli/models/edmd.py", "koopcli/params.py"]
    assert all(v.startswith("sha256:") and len(v) == 7 + 64 for v in before.values())
    (root / "models/edmd.py").write_text("k = 4\n")
    after = cd.digest(root, train)
    assert [f for f in before if before[f] != after[f]] == ["koopcli/models/edmd.py"]


def test_a_family_file_is_byte_stable_and_ignores_other_code_and_bytecode(tmp_path: Path
                                                                          ) -> None:
    root = toy_package(tmp_path)
    paths = ("io", "params.py")
    text = cd.family_file("train", paths, root)
    assert json.loads(text)["paths"] == list(paths)
    (root / "report/html.py").write_text("h = 5\n")      # another family's code
    (root / "io/__pycache__").mkdir()
    (root / "io/__pycache__/store.cpython-311.pyc").write_bytes(b"\x00bytecode")
    (root / "io/store.pyc").write_bytes(b"\x00")
    assert cd.family_file("train", paths, root) == text


def test_a_path_the_table_names_that_is_gone_is_one_error(tmp_path: Path) -> None:
    root = toy_package(tmp_path)
    with pytest.raises(KoopError, match=r"FAMILY_CODE names 'systems/gone'.*correct the table"):
        cd.digest(root, ("io", "systems/gone"))


def test_system_families_expand_per_module_and_the_rest_once() -> None:
    names = cd.family_names(["block", "peg"])
    assert set(names) == {"simulate-block", "simulate-peg", "evaluate-block", "evaluate-peg",
                          "cluster-rbf", "train", "control", "params", "report"}
    assert "systems/peg" in names["simulate-peg"] and "systems/peg" not in names[
        "simulate-block"]
    assert all(cd.SYSTEM not in p for paths in names.values() for p in paths)


def test_every_path_of_the_shipped_table_exists_for_every_system_module() -> None:
    root = cd.package_root()
    for name, paths in cd.family_names(MODULES).items():
        for rel in paths:
            assert cd.files_of(root, [rel]), f"{name}: {rel} holds no file"


def test_digest_code_writes_one_file_per_family_and_rewrites_it_identically(tmp_path: Path
                                                                           ) -> None:
    runner = CliRunner()
    first = runner.invoke(app, ["digest-code", "--data-dir", str(tmp_path)])
    assert first.exit_code == 0, first.output
    out = tmp_path / "code"
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"{n}.json" for n in cd.family_names(MODULES))
    texts = {p.name: p.read_bytes() for p in out.iterdir()}
    (out / "stale.json").write_text("{}")                 # replaced, not merged
    again = runner.invoke(app, ["digest-code", "--data-dir", str(tmp_path)])
    assert again.exit_code == 0, again.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == texts
    train = json.loads(texts["train.json"])
    assert "koopcli/models/edmd.py" in train["files"]
    assert not [f for f in train["files"] if f.startswith("koopcli/report/")]
    assert not list(tmp_path.glob(".code.*"))             # no temporary sibling left


# What each stage kind loads: its stage module and the registry entries it looks up (the
# system of each module, every model and lift for the fits and their evaluation).
_PROBES = {
    "simulate": "import koopcli.stages.simulate\nfrom koopcli.systems import get_system\n"
                "for m in MODULES: get_system(m)",
    "cluster-rbf": "import koopcli.stages.cluster_rbf",
    "train": "import koopcli.stages.train\nfrom koopcli.models import MODELS\n"
             "from koopcli.observables import LIFTS\nlist(MODELS.values()); list(LIFTS.values())",
    "evaluate": "import koopcli.stages.evaluate, koopcli.stages.measured\n"
                "from koopcli.models import MODELS\nfrom koopcli.observables import LIFTS\n"
                "from koopcli.systems import get_system\n"
                "list(MODELS.values()); list(LIFTS.values())\nfor m in MODULES: get_system(m)",
    "control": "import koopcli.stages.control, koopcli.stages.control_peg\n"
               "from koopcli.models import MODELS\nlist(MODELS.values())",
    "report": "import koopcli.stages.report",
    "params": "import koopcli.stages.params_digest",
    "schema": "import koopcli.params",
}
_PLUMBING = {"__init__.py", "errors.py", "progress.py", "registry.py", "stages/__init__.py",
             "systems/__init__.py"}


def _loaded(code: str) -> subprocess.Popen:
    probe = (f"from koopcli.systems import MODULES\n{code}\nimport json, sys\n"
             "print(json.dumps(sorted(m.__file__ for n, m in list(sys.modules.items())\n"
             "    if n.startswith('koopcli') and getattr(m, '__file__', None))))")
    return subprocess.Popen([sys.executable, "-c", probe], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)


def test_every_module_a_stage_imports_is_in_its_family() -> None:
    """Beyond plumbing and the params schemas (which validate every stage's section), each
    koopcli module a stage kind loads is in the digest its stages depend on: a change to it
    reruns them."""
    root = cd.package_root()
    running = {kind: _loaded(code) for kind, code in _PROBES.items()}
    loaded: dict[str, set[str]] = {}
    for kind, proc in running.items():
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-2000:]
        loaded[kind] = {Path(f).resolve().relative_to(root).as_posix()
                        for f in json.loads(out.strip().splitlines()[-1])}
    exempt = loaded.pop("schema") | _PLUMBING
    families = cd.family_names(MODULES)
    for kind, modules in loaded.items():
        covered = {f.relative_to(root).as_posix()
                   for name, paths in families.items()
                   if name == kind or name.startswith(f"{kind}-")
                   for f in cd.files_of(root, paths)}
        assert not sorted(modules - exempt - covered), kind
