"""Cached DVC commands and koop's start-up, with and without ruamel's C parser.

Plain script, run in an up-to-date study: ``python benchmarks/bench_dvc.py [--repeat 3]``.
Prints a Markdown table of the median wall time of ``dvc status``, a cached ``dvc repro``
(nothing to run) and ``koop --help`` over ``--repeat`` runs, each DVC command once with
``ruamel.yaml.clib`` importable and once with it blocked (``sys.modules`` entry ``None``),
interleaved so that the machine's drift hits both alike. Needs the study's ``dvc.lock`` to
match the workspace (else ``dvc repro`` would run stages: the script refuses).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

BLOCKED = ("import sys; sys.modules['_ruamel_yaml'] = None; "
           "from dvc.cli import main; sys.exit(main(sys.argv[1:]))")
WITH_C = "import sys; from dvc.cli import main; sys.exit(main(sys.argv[1:]))"


def timed(argv: list[str]) -> tuple[float, str]:
    started = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {done.stderr.strip()[-400:]}")
    return time.perf_counter() - started, done.stdout + done.stderr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    py = sys.executable
    commands = {"dvc status": ["status", "-q"], "cached dvc repro": ["repro"]}
    times: dict[tuple[str, str], list[float]] = {}
    for _ in range(args.repeat):
        for label, dvc_args in commands.items():
            for parser, code in (("C parser", WITH_C), ("pure Python", BLOCKED)):
                seconds, out = timed([py, "-c", code, *dvc_args])
                if "Running stage" in out:
                    raise SystemExit("dvc repro ran a stage: bring the study up to date first")
                times.setdefault((label, parser), []).append(seconds)
        seconds, _ = timed([py, "-m", "koopcli", "--help"])
        times.setdefault(("koop --help", "-"), []).append(seconds)
    print(f"| command | ruamel parser | median wall (s) over {args.repeat} |")
    print("|---|---|---|")
    for (label, parser), values in times.items():
        print(f"| {label} | {parser} | {statistics.median(values):.2f} |")


if __name__ == "__main__":
    main()
