"""Cached DVC commands, the fixed cost of one stage and koop's start-up.

Plain script, run in an up-to-date study: ``python benchmarks/bench_dvc.py [--repeat 3]``.
Prints a Markdown table of the median wall time over ``--repeat`` runs of ``dvc status``, a
cached ``dvc repro`` (nothing to run), the cheapest stage alone (``koop train --system block
--model freeze``, a fit of 0 s: imports, params, one read and one write) and through DVC
(``dvc repro -s -f train@block-freeze``, which rewrites the same lock entry), and ``koop
--help``. With ``--against DIR`` the cached commands and the one-stage repro also run in
``DIR`` (another up-to-date study), in turn with this one's. Each DVC status/repro runs
once with ``ruamel.yaml.clib`` importable and once with it blocked (``sys.modules`` entry
``None``) unless ``--c-parser-only``; all are interleaved so that the machine's drift hits
each alike. Needs the study's ``dvc.lock`` to match the
workspace (else ``dvc repro`` would run stages: the script refuses).

``--stand-in DIR --source REPO`` first builds, in ``DIR``, a study of the shape of
``REPO``'s: its ``koopcli/``, ``dvc.yaml`` and ``params.yaml``, the ``code`` and ``params``
stages real (``python -m koopcli`` of that copy), every other stage a stand-in that writes
a small file at each of its outputs; ``dvc repro`` once, then the cached commands are timed
there (no ``koop train`` row). It measures DVC's own cost of a pipeline's shape (91 stages
of the default study in seconds, without running the study), before and after a change of
dvc.yaml or the digest stages: build one stand-in from a checkout of each.

Before the table it prints what DVC walks (files and folders under ``data/``, the lock's
size) and DVC's own part of a stage: ``dvc --version`` (its start-up) and the round-trip
parse and dump of ``dvc.lock`` that ``dvc repro`` does for every stage it runs, timed in
this process with the parser DVC uses.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

BLOCKED = ("import sys; sys.modules['_ruamel_yaml'] = None; "
           "from dvc.cli import main; sys.exit(main(sys.argv[1:]))")
WITH_C = "import sys; from dvc.cli import main; sys.exit(main(sys.argv[1:]))"


STAGE = "train@block-freeze"


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(argv: list[str], env: dict[str, str] | None = None, cwd: str | None = None
          ) -> tuple[tuple[float, float], str]:
    """(wall, CPU) seconds of one run, and its output. The CPU time (user + system of the
    command and its children) stays near the idle wall time on a busy machine."""
    cpu = _children_cpu()
    started = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, check=False, env=env,
                          cwd=cwd)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {done.stderr.strip()[-400:]}")
    return (time.perf_counter() - started, _children_cpu() - cpu), done.stdout + done.stderr


def study_shape(data: str = "data", lock: str = "dvc.lock") -> str:
    """Files and folders under ``data`` and the size of ``lock``, one line."""
    files = folders = 0
    for _, dirs, names in os.walk(data):
        folders += len(dirs)
        files += len(names)
    return (f"{data}/: {files} files in {folders} folders; {lock}: "
            f"{os.path.getsize(lock) / 1000:.0f} kB")


def lock_round_trip(lock: str = "dvc.lock", repeat: int = 3) -> tuple[float, float]:
    """Median seconds (parse, dump) of ``lock`` with DVC's round-trip YAML (what ``dvc
    repro`` does to it for every stage it runs)."""
    import io

    from dvc.utils.serialize._yaml import _get_yaml

    text = open(lock, encoding="utf-8").read()
    parse, dump = [], []
    for _ in range(repeat):
        started = time.perf_counter()
        doc = _get_yaml().load(text)
        parse.append(time.perf_counter() - started)
        started = time.perf_counter()
        _get_yaml().dump(doc, io.StringIO())
        dump.append(time.perf_counter() - started)
    return statistics.median(parse), statistics.median(dump)


STAND_IN = ("import pathlib, sys\n"
            "for p in sys.argv[1:]:\n"
            "    path = pathlib.Path(p)\n"
            "    path.parent.mkdir(parents=True, exist_ok=True)\n"
            "    path.write_text(p)\n")


def build_stand_in(source: str, folder: str) -> None:
    """A study of ``source``'s shape in ``folder`` whose stages (but ``code`` and
    ``params``) only write their outputs, reproduced once (see the module docstring)."""
    import shutil

    import yaml

    shutil.rmtree(folder, ignore_errors=True)
    os.makedirs(folder)
    shutil.copytree(os.path.join(source, "koopcli"), os.path.join(folder, "koopcli"),
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(os.path.join(source, "params.yaml"), folder)
    pipeline = yaml.safe_load(open(os.path.join(source, "dvc.yaml"), encoding="utf-8"))
    for name, stage in pipeline["stages"].items():
        body = stage.get("do", stage)
        if name in ("code", "params"):
            body["cmd"] = body["cmd"].replace("koop ", f"{sys.executable} -m koopcli ", 1)
            continue
        outs = [next(iter(o)) if isinstance(o, dict) else o
                for key in ("outs", "metrics", "plots") for o in body.get(key, [])]
        script = os.path.join(folder, "stand_in.py")
        body["cmd"] = f"{sys.executable} {script} " + " ".join(outs)
    with open(os.path.join(folder, "stand_in.py"), "w", encoding="utf-8") as f:
        f.write(STAND_IN)
    with open(os.path.join(folder, "dvc.yaml"), "w", encoding="utf-8") as f:
        yaml.safe_dump(pipeline, f, sort_keys=False)
    with open(os.path.join(folder, ".dvcignore"), "w", encoding="utf-8") as f:
        f.write("__pycache__\n")
    for args in (["init", "--no-scm", "-q"], ["repro", "-q"]):
        done = subprocess.run([sys.executable, "-c", WITH_C, *args], cwd=folder,
                              capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise SystemExit(f"dvc {' '.join(args)} in {folder}: {done.stderr[-600:]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--c-parser-only", action="store_true",
                    help="skip the runs with ruamel's C parser blocked")
    ap.add_argument("--against", metavar="DIR",
                    help="another up-to-date study (say a clone of an older commit with its "
                    "outputs checked out): its cached dvc status and repro run in turn with "
                    "this one's, for a before/after on one machine")
    ap.add_argument("--stand-in", metavar="DIR",
                    help="build a stand-in study of --source's shape in DIR and time there")
    ap.add_argument("--source", default=".", help="the repository --stand-in copies")
    args = ap.parse_args()
    py = sys.executable
    if args.stand_in:
        build_stand_in(os.path.abspath(args.source), args.stand_in)
        os.chdir(args.stand_in)
    # the stage's command is `koop ...`: the interpreter's own bin folder first on PATH
    env = {**os.environ, "PATH": os.pathsep.join([os.path.dirname(py), os.environ["PATH"]])}
    commands = {"dvc status": ["status", "-q"], "cached dvc repro": ["repro"]}
    parsers = [("C parser", WITH_C)] + ([] if args.c_parser_only else
                                        [("pure Python", BLOCKED)])
    print(study_shape())
    if args.against:
        print(f"{args.against}: " + study_shape(os.path.join(args.against, "data"),
                                                os.path.join(args.against, "dvc.lock")))
    parse, dump = lock_round_trip(repeat=args.repeat)
    print(f"dvc.lock round trip (in process, median of {args.repeat}): parse {parse:.2f} s, "
          f"dump {dump:.2f} s")
    times: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for _ in range(args.repeat):
        seconds, _ = timed([py, "-c", WITH_C, "--version"], env)
        times.setdefault(("dvc --version (start-up)", "-"), []).append(seconds)
        for label, dvc_args in commands.items():
            for parser, code in parsers:
                seconds, out = timed([py, "-c", code, *dvc_args], env)
                if "Running stage" in out:
                    raise SystemExit("dvc repro ran a stage: bring the study up to date first")
                times.setdefault((label, parser), []).append(seconds)
                if args.against and parser == "C parser":
                    seconds, out = timed([py, "-c", code, *dvc_args], env, cwd=args.against)
                    if "Running stage" in out:
                        raise SystemExit(f"dvc repro ran a stage in {args.against}")
                    times.setdefault((f"{label} in {args.against}", parser), []).append(seconds)
        if not args.stand_in and not os.path.isfile("stand_in.py"):
            seconds, _ = timed([py, "-m", "koopcli", "train", "--system", "block", "--model",
                                "freeze"], env)
            times.setdefault(("koop train --system block --model freeze", "-"),
                             []).append(seconds)
        seconds, _ = timed([py, "-c", WITH_C, "repro", "-s", "-f", STAGE], env)
        times.setdefault((f"dvc repro -s -f {STAGE}", "C parser"), []).append(seconds)
        if args.against:  # the same koop command, under the other study's DVC files
            seconds, _ = timed([py, "-c", WITH_C, "repro", "-s", "-f", STAGE], env,
                               cwd=args.against)
            times.setdefault((f"dvc repro -s -f {STAGE} in {args.against}", "C parser"),
                             []).append(seconds)
        if os.path.isfile(os.path.join("koopcli", "stages", "status.py")):
            seconds, _ = timed([py, "-m", "koopcli", "status"], env)
            times.setdefault(("koop status", "-"), []).append(seconds)
        seconds, _ = timed([py, "-m", "koopcli", "--help"], env)
        times.setdefault(("koop --help", "-"), []).append(seconds)
    print(f"| command | ruamel parser | median wall (s) over {args.repeat} | median CPU (s) |")
    print("|---|---|---|---|")
    for (label, parser), values in times.items():
        wall = statistics.median(v[0] for v in values)
        cpu = statistics.median(v[1] for v in values)
        print(f"| {label} | {parser} | {wall:.2f} | {cpu:.2f} |")


if __name__ == "__main__":
    main()
