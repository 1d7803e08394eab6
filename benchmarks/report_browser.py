"""The report in a real browser: a headless Chromium screenshot and layout check.

Plain script: ``python benchmarks/report_browser.py [reports/report.html] [--width 1366 1280]
[--out DIR] [--check]``. For each laptop width it loads the report in headless Chromium,
saves a screenshot of the first screen (``DIR/report-<width>.png``) and prints what a reader
sees: whether the page scrolls sideways (any element wider than the window), where the
overview heading starts, how many of its verdict lines fit on the first screen, and whether
every embedded figure decoded. With ``--check`` it exits 1 when the report fails any of
these or loads anything from the network (it must stay one offline file), and 3 when no
Chromium is installed (``tests/test_report_browser.py`` skips then).
"""

from __future__ import annotations

import argparse
import html
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "chrome")
HEIGHT = 800  # px of the window; the page's own viewport is a little less

# appended to a copy of the report: measures the layout once everything has loaded and
# leaves the result on <body> for --dump-dom
PROBE = """<script>
window.addEventListener('load', function () {
  var w = window.innerWidth, h = window.innerHeight;
  var overview = document.getElementById('overview');
  var images = Array.from(document.images);
  var wide = Array.from(document.querySelectorAll('body *')).filter(function (e) {
    return e.getBoundingClientRect().right > w + 1; });
  var verdicts = overview ? Array.from(document.querySelectorAll('ul.verdicts li')) : [];
  document.body.setAttribute('data-probe', JSON.stringify({
    viewport: [w, h],
    page_width: document.documentElement.scrollWidth,
    too_wide: wide.slice(0, 5).map(function (e) { return e.tagName.toLowerCase(); }),
    overview_top: overview ? overview.getBoundingClientRect().top : null,
    verdicts_on_first_screen: verdicts.filter(function (e) {
      return e.getBoundingClientRect().bottom <= h; }).length,
    images: images.length,
    images_broken: images.filter(function (i) {
      return !i.complete || i.naturalWidth === 0; }).length
  }));
});
</script>"""

_REMOTE = re.compile(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", re.IGNORECASE)


def browser() -> str | None:
    """The path of an installed Chromium (or Chrome), else ``None``."""
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    return None


def _run(exe: str, url: str, width: int, *extra: str) -> str:
    with tempfile.TemporaryDirectory() as profile:
        done = subprocess.run(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             "--no-first-run", f"--user-data-dir={profile}", f"--window-size={width},{HEIGHT}",
             "--virtual-time-budget=20000", *extra, url],
            capture_output=True, text=True, timeout=180, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{exe} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return done.stdout


def layout(exe: str, report: Path, width: int, shot: Path | None = None) -> dict[str, Any]:
    """What ``report`` looks like in a window ``width`` px wide (the probe's fields), and its
    first screen saved to ``shot`` if given."""
    text = report.read_text(encoding="utf-8")
    end = text.rfind("</body>")
    with tempfile.TemporaryDirectory() as tmp:
        probed = Path(tmp) / "probed.html"
        probed.write_text(text[:end] + PROBE + text[end:] if end >= 0 else text + PROBE,
                          encoding="utf-8")
        dom = _run(exe, probed.as_uri(), width, "--dump-dom")
    found = re.search(r'data-probe="([^"]*)"', dom)
    if not found:
        raise SystemExit(f"{report}: the layout probe did not run (no 'load' event?)")
    facts: dict[str, Any] = json.loads(html.unescape(found.group(1)))
    if shot is not None:
        shot.parent.mkdir(parents=True, exist_ok=True)
        _run(exe, report.resolve().as_uri(), width, f"--screenshot={shot.resolve()}")
        facts["screenshot"] = str(shot)
    return facts


def problems(facts: dict[str, Any]) -> list[str]:
    """What a reader at this width would be let down by (empty: nothing)."""
    width, height = facts["viewport"]
    out = []
    if facts["page_width"] > width or facts["too_wide"]:
        out.append(f"scrolls sideways at {width} px: page {facts['page_width']} px wide "
                   f"({', '.join(facts['too_wide'])} too wide)")
    if facts["overview_top"] is None:
        out.append("no overview (#overview)")
    elif facts["overview_top"] >= height or facts["verdicts_on_first_screen"] < 1:
        out.append(f"the overview starts at {facts['overview_top']:.0f} px and no verdict line "
                   f"fits on the first screen ({height} px)")
    if facts["images_broken"]:
        out.append(f"{facts['images_broken']} of {facts['images']} figures did not decode")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("report", nargs="?", type=Path, default=Path("reports/report.html"))
    parser.add_argument("--width", type=int, nargs="+", default=[1366, 1280])
    parser.add_argument("--out", type=Path, default=None, help="folder for the screenshots")
    parser.add_argument("--check", action="store_true", help="exit 1 on any problem")
    args = parser.parse_args(argv)
    exe = browser()
    if exe is None:
        print("no Chromium or Chrome installed", file=sys.stderr)
        return 3
    if not args.report.is_file():
        print(f"{args.report}: no report; run `koop report`", file=sys.stderr)
        return 2
    failed = []
    remote = _REMOTE.findall(args.report.read_text(encoding="utf-8"))
    if remote:
        failed.append(f"loads {len(remote)} resources from the network: not one offline file")
    for width in args.width:
        shot = args.out / f"report-{width}.png" if args.out else None
        facts = layout(exe, args.report, width, shot)
        found = problems(facts)
        failed += found
        print(json.dumps({"width": width, **facts, "problems": found}))
    for line in failed:
        print(f"problem: {line}", file=sys.stderr)
    return 1 if args.check and failed else 0


if __name__ == "__main__":
    sys.exit(main())
