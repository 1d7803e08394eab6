"""The report in a real browser (``benchmarks/report_browser.py``): headless Chromium at a
laptop's width finds the overview on the first screen, nothing wider than the window, every
figure decoded. Skipped where no Chromium is installed; the verdict rules run everywhere."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import Study

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "report_browser.py"
_spec = importlib.util.spec_from_file_location("report_browser", SCRIPT)
assert _spec is not None and _spec.loader is not None
rb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rb)

needs_browser = pytest.mark.skipif(rb.browser() is None, reason="no Chromium installed")

GOOD = {"viewport": [1366, 700], "page_width": 1366, "too_wide": [], "overview_top": 120.0,
        "verdicts_on_first_screen": 5, "images": 3, "images_broken": 0}


def test_a_report_that_answers_first_has_no_problems() -> None:
    assert rb.problems(GOOD) == []


@pytest.mark.parametrize(("change", "said"), [
    ({"page_width": 1900, "too_wide": ["table"]}, "scrolls sideways at 1366 px"),
    ({"overview_top": None, "verdicts_on_first_screen": 0}, "no overview"),
    ({"overview_top": 950.0, "verdicts_on_first_screen": 0}, "starts at 950 px"),
    ({"images_broken": 1}, "1 of 3 figures did not decode"),
])
def test_each_letdown_is_named(change: dict, said: str) -> None:
    (problem,) = rb.problems({**GOOD, **change})
    assert said in problem


def _check(report: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), str(report), "--out", str(tmp_path),
                           "--check"], capture_output=True, text=True, timeout=600)


@needs_browser
def test_the_report_reads_at_a_laptops_width(tiny_study: Study, tmp_path: Path) -> None:
    done = _check(tiny_study.reports / "report.html", tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert '"problems": []' in done.stdout
    for width in (1366, 1280):
        shot = tmp_path / f"report-{width}.png"
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@needs_browser
def test_a_table_wider_than_the_window_fails_the_check(tiny_study: Study,
                                                       tmp_path: Path) -> None:
    text = (tiny_study.reports / "report.html").read_text()
    wide = '<table style="width:3000px;min-width:3000px"><tr><td>x</td></tr></table>'
    bad = tmp_path / "wide.html"
    bad.write_text(text.replace("</body>", wide + "</body>"))
    done = _check(bad, tmp_path)
    assert done.returncode == 1
    assert "scrolls sideways" in done.stderr


def test_a_report_that_loads_from_the_network_fails_the_check(tmp_path: Path) -> None:
    if rb.browser() is None:
        pytest.skip("no Chromium installed")
    page = tmp_path / "remote.html"
    page.write_text('<!DOCTYPE html><html><body><h2 id="overview">Overview</h2>'
                    '<ul class="verdicts"><li>a verdict</li></ul>'
                    '<script src="https://cdn.example.invalid/vega.js"></script></body></html>')
    done = _check(page, tmp_path)
    assert done.returncode == 1 and "from the network" in done.stderr
