"""The fixed cost of a stage: the CLI and the registries import only what a lookup needs.

Each check runs in a fresh interpreter (``sys.modules`` of this test session already holds
everything). A stage of the block that loads numba, scipy, torch or matplotlib pays up to
2 s of imports for nothing (benchmarks/README.md, "Cached DVC and the fixed cost of a
stage").
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from koopcli.models import FITTED, MODELS, get_model
from koopcli.observables import LIFTS
from koopcli.registry import Registry
from koopcli.systems import MODULES, RECORDED, SYSTEMS, get_system

HEAVY = ("torch", "numba", "scipy", "matplotlib")
ROOT = Path(__file__).resolve().parents[1]


def loaded_after(code: str) -> list[str]:
    """The heavy packages in ``sys.modules`` after running ``code`` in a new interpreter."""
    probe = (f"{code}\nimport json, sys\n"
             f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          check=True, cwd=ROOT)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_importing_the_cli_and_its_help_load_no_heavy_package() -> None:
    assert loaded_after("import koopcli, koopcli.cli") == []
    help_then_probe = ("import sys\nfrom koopcli.cli import app\nsys.argv = ['koop', '--help']\n"
                       "try:\n    app()\nexcept SystemExit:\n    pass")
    assert loaded_after(help_then_probe) == []


def test_a_block_stage_validates_the_whole_study_without_heavy_packages() -> None:
    # the shipped params name the peg (numba kernels) and deep models (torch): validating them
    # needs their Config classes only
    code = ("from koopcli.params import load_params\n"
            "from koopcli.models import get_model\n"
            "from koopcli.systems import get_system\n"
            "from koopcli.io import artefacts\n"
            "from koopcli.stages import train\n"
            "p = load_params('params.yaml')\n"
            "assert 'peg' in p.systems and 'dkn' in p.all_models\n"
            "get_model('freeze').estimator, get_system('block'), get_system('peg')")
    assert loaded_after(code) == []


def test_registry_lookups_resolve_the_registered_classes() -> None:
    from koopcli.models.edmd import Freeze
    from koopcli.systems.block import SlidingBlock
    from koopcli.systems.peg import Peg

    assert get_model("freeze").estimator is Freeze
    assert SYSTEMS["block"] is SlidingBlock and get_system("peg") is Peg
    assert MODULES["peg"] is SYSTEMS["peg"] and set(MODULES) == set(SYSTEMS) | set(RECORDED)
    for name in SYSTEMS:  # each line names its class under the class's own name
        assert SYSTEMS[name].name == name
    for name in RECORDED:
        assert RECORDED[name].name == name
    for kind in FITTED:
        assert FITTED[kind].kind == kind
    for name, spec in MODELS.items():
        assert spec.estimator.__name__ == spec.estimator_ref.rpartition(":")[2], name
    for kind in LIFTS:
        assert LIFTS[kind].kind == kind


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(KeyError, match=r"unknown model 'nosuch'; choose one of \['combined'"):
        get_model("nosuch")
    with pytest.raises(KeyError, match=r"unknown system 'nosuch'; choose one of \['block'"):
        get_system("nosuch")
    assert FITTED.get("nosuch") is None and "nosuch" not in SYSTEMS


def test_a_registry_imports_an_entry_only_when_it_is_looked_up() -> None:
    reg: Registry[object] = Registry({"ok": "json:dumps", "broken": "koopcli.no_such_module:x"})
    assert sorted(reg) == ["broken", "ok"] and len(reg) == 2 and "broken" in reg
    assert reg["ok"] is json.dumps and reg.ref("broken") == "koopcli.no_such_module:x"
    with pytest.raises(ModuleNotFoundError):
        reg["broken"]
