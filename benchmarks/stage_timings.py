"""Collect the wall times that the stages wrote to ``data/<entry>/timing/*.json``.

Plain script: ``python benchmarks/stage_timings.py [--data-dir data]`` prints a Markdown
table (stage, seconds) after a ``dvc repro``; the stages record their own fit, simulation
and rollout times there because the cached artefacts must stay byte-stable.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data-dir", type=Path, default=Path("data"))
    args = ap.parse_args()
    rows = []
    for path in sorted(args.data_dir.glob("*/timing/*.json")):
        facts = json.loads(path.read_text())
        seconds = facts.get("fit_seconds", facts.get("simulate_seconds"))
        if seconds is None:
            continue
        rows.append((facts.get("stage", path.stem), float(seconds)))
    print("| stage | wall (s) |\n|---|---|")
    for stage, seconds in rows:
        print(f"| {stage} | {seconds:.1f} |")
    print(f"| total of these | {sum(s for _, s in rows):.0f} |")


if __name__ == "__main__":
    main()
