"""Every ```python block of README.md runs (issue 32: a recipe that fails is a bug).

The blocks run in README order in one namespace (a later block may use what an earlier one
defined), in a fresh folder that is the working directory and holds what a reader's clone
has after the tiny study ran: ``params.yaml`` and ``data/`` of the tiny block study (entry
``block``; models freeze, dmd, knn, poly, rbf, rbf_uniform; tests/conftest.py) with
``data/block/export/rbf.npz`` and ``rbf.json`` exported. A block that needs anything else
makes it itself, as the recorded-data block writes its recordings. Every block runs, and
each failure is listed with its README line.
"""

from __future__ import annotations

import re
import shutil
import traceback
from pathlib import Path

import pytest

from .conftest import Study, koop

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"^```(?:python|py)[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """``(line number, code)`` of every fenced python block of Markdown ``text``."""
    return [(text.count("\n", 0, m.start()) + 2, m.group(1)) for m in FENCE.finditer(text)]


def test_the_block_finder_sees_fenced_python_only() -> None:
    text = "intro\n```python\na = 1\n```\n```bash\nls\n```\n\n```py\nb = 2\n```\n"
    assert python_blocks(text) == [(3, "a = 1\n"), (10, "b = 2\n")]


@pytest.fixture
def reader_folder(tiny_study: Study, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    shutil.copytree(tiny_study.data, tmp_path / "data")
    shutil.copy(tiny_study.params, tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)
    for fmt in ("npz", "json"):
        done = koop("export", "--system", "block", "--model", "rbf", "--format", fmt,
                    "--params", "params.yaml", "--data-dir", "data")
        assert done.exit_code == 0, done.output
    return tmp_path


def test_every_python_block_of_the_readme_runs(reader_folder: Path) -> None:
    blocks = python_blocks(README.read_text())
    assert blocks, "README.md holds no python block"
    scope: dict = {"__name__": "__readme__"}
    failures = []
    for line, code in blocks:
        try:
            exec(compile(code, f"README.md:{line}", "exec"), scope)  # noqa: S102
        except Exception as exc:  # noqa: BLE001 - every failing block is reported
            where = traceback.extract_tb(exc.__traceback__)[-1]
            failures.append(f"README.md line {line} (block line {where.lineno}): "
                            f"{type(exc).__name__}: {exc}")
    assert not failures, "README python blocks that fail:\n" + "\n".join(failures)


def test_the_layout_names_only_what_the_tree_holds_and_every_package() -> None:
    """README's "Layout" block: every ``koopcli/...`` path it names exists, and every
    package folder of ``koopcli/`` is named (issue 33: the layout matches the tree)."""
    text = README.read_text()
    block = re.search(r"^## Layout\n\n```\n(.*?)^```", text, re.S | re.M)
    assert block, "README.md has no Layout block"
    root = README.parent
    named = set(re.findall(r"koopcli/[\w/.]+", block.group(1)))
    # "koopcli/sweep.py, sweep_model.py": a bare file name after a comma is in koopcli/ too
    for rest in re.findall(r"^koopcli/[\w.]+\.py, ([\w.]+\.py)", block.group(1), re.M):
        named.add(f"koopcli/{rest}")
    missing = sorted(p for p in named if not (root / p.rstrip("/")).exists())
    assert not missing, f"README's layout names paths that do not exist: {missing}"
    packages = {f"koopcli/{p.name}/" for p in (root / "koopcli").iterdir()
                if p.is_dir() and (p / "__init__.py").is_file()}
    unnamed = sorted(p for p in packages if p not in named)
    assert not unnamed, f"README's layout leaves out the packages {unnamed}"
