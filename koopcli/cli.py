"""The ``koop`` command line: one thin command per pipeline stage.

Each command resolves paths, loads params and forwards to ``koopcli.stages.<stage>.run``.
Heavy imports (numpy, zarr, torch) happen inside the commands so ``koop --help`` is fast.
A ``KoopError`` becomes one ``error: ...`` line on stderr and exit code 2.
"""

from __future__ import annotations

import errno
import re
import sys
from collections.abc import Callable
from contextlib import contextmanager
from functools import wraps
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

app = typer.Typer(
    name="koop",
    help="Koopman models of rigid bodies making and breaking contact: "
    "simulate -> cluster-rbf -> train -> evaluate -> report.",
    add_completion=False,
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    # plain help: rich's help renderer alone costs more start-up time than koop itself
    rich_markup_mode=None,
)

F = TypeVar("F", bound=Callable[..., Any])

ParamsOpt = Annotated[Path, typer.Option("--params", "-p", help="params file")]
SystemOpt = Annotated[
    str,
    typer.Option("--system", "-s",
                 help="study entry (a key of `systems` in params.yaml; `koop list` shows them)"),
]
ModelOpt = Annotated[
    str,
    typer.Option("--model", "-m",
                 help="model family (in `models` or `rbf_models`; `koop list` shows all)"),
]
DataOpt = Annotated[Path, typer.Option("--data-dir", help="root of the default artefact paths")]
PathOpt = Annotated[Path | None, typer.Option(help="override the default path")]


def _fail(message: str) -> None:
    for line in message.splitlines() or [message]:
        print(f"error: {line}", file=sys.stderr)
    raise typer.Exit(2)


_TEMP_SIBLING = re.compile(r"\.([^/]+)\.(?:tmp|old)-[0-9a-f]{8,32}(?:\.zip)?")


def _os_error_line(exc: OSError) -> str:
    """One line for an OS error: the artefact it concerns (not its temporary sibling)."""
    where = str(exc.filename) if exc.filename else "a file koop uses"
    where = _TEMP_SIBLING.sub(r"\1", where)
    for part in where.split("/"):  # a path inside an artefact: name the artefact
        if part.endswith(".zarr"):
            where = where[: where.index(part) + len(part)]
            break
    why = exc.strerror or type(exc).__name__
    if exc.errno == errno.EISDIR:
        return f"{where}: is a directory; give a file"
    if exc.errno == errno.ENOSPC:
        return f"{where}: {why}; free disk space and rerun"
    return f"{where}: {why}"


CARRIED = {"params": "--params", "data_dir": "--data-dir"}
"""Options a suggested command repeats when the user gave them (``koopcli.errors.koop_command``)."""


def _given_options(func: Callable[..., Any], kwargs: dict[str, Any]) -> tuple[str, ...]:
    """The argv words of the :data:`CARRIED` options in ``kwargs`` that differ from their
    defaults in ``func``'s signature."""
    import inspect

    words: list[str] = []
    parameters = inspect.signature(func).parameters
    for name, flag in CARRIED.items():
        if name in kwargs and name in parameters:
            default = parameters[name].default
            if kwargs[name] is not None and Path(kwargs[name]) != Path(default):
                words += [flag, str(kwargs[name])]
    return tuple(words)


def user_errors(func: F) -> F:
    """Turn ``KoopError`` (bad params, paths, artefacts) into exit code 2 with one line each.

    While the command runs, the options it was given that a suggested command must repeat
    (``--params``, ``--data-dir``) are in ``koopcli.errors.COMMAND_OPTIONS``."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from koopcli.errors import COMMAND_OPTIONS, KoopError

        token = COMMAND_OPTIONS.set(_given_options(func, kwargs))
        try:
            return func(*args, **kwargs)
        except KoopError as exc:
            _fail(str(exc))
        except BrokenPipeError:  # `koop params | head`: the reader left, nothing to say
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise typer.Exit(0) from None
        except OSError as exc:
            # writes are translated where they happen (koopcli.io.store); this is the rest
            _fail(_os_error_line(exc))
        except KeyboardInterrupt:
            print("interrupted; completed artefacts were left as they were", file=sys.stderr)
            raise typer.Exit(130) from None
        finally:
            COMMAND_OPTIONS.reset(token)

    return wrapper  # type: ignore[return-value]


@contextmanager
def _writing(*outputs: Path) -> Any:
    """Hold the write lock of every output of a command, so two runs cannot interleave.

    Folders made for the outputs (``data/<entry>/`` of a first run) are removed again, when
    empty, if the command fails: a failed run leaves nothing behind."""
    from contextlib import ExitStack

    from koopcli.io.store import output_lock

    made = []
    for out in outputs:
        folder = Path(out).absolute().parent
        while not folder.exists() and folder != folder.parent:
            made.append(folder)
            folder = folder.parent
    try:
        with ExitStack() as stack:
            for out in outputs:
                stack.enter_context(output_lock(out))
            yield
    except BaseException:
        for folder in sorted(set(made), key=lambda f: len(f.parts), reverse=True):
            try:
                folder.rmdir()  # only if empty: what another writer put there stays
            except OSError:
                pass
        raise


def _load(params: Path, entry: str | None = None, model: str | None = None,
          stage: str | None = None, control: str | None = None) -> Any:
    """The params file, validated; ``stage``: only as far as that stage kind reads it, and
    handed back as the view of its declared keys (``koopcli.stages.contract``)."""
    from koopcli.errors import ParamsError, did_you_mean

    if stage is None:
        from koopcli.params import load_params

        p = load_params(params)
    else:
        from koopcli.stages import contract

        declared = contract.declaration(stage)
        p = contract.validate(declared, params, entry, model, control)
    if entry is not None and entry not in p.systems:
        raise ParamsError(f"--system: {entry!r} is not a study entry; choose one of "
                          f"{sorted(p.systems)}{did_you_mean(entry, p.systems)}")
    known = p.all_models if entry is None else p.models_of(entry)  # entry: its own too
    if model is not None and model not in known:
        raise ParamsError(f"--model: {model!r} is not in the study; choose one of "
                          f"{list(known)}{did_you_mean(model, known)}")
    return p if stage is None else contract.scope(p, declared, declared.where, entry, model,
                                                  control)


@app.command()
@user_errors
def simulate(
    system: SystemOpt = "block",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out: PathOpt = None,
    scheduler: Annotated[str | None, typer.Option(
        envvar="KOOP_SCHEDULER",
        help="address of a running dask.distributed scheduler (tcp://host:8786): chunks of "
        "drops run on its workers, which must see the output path")] = None,
    workers: Annotated[int, typer.Option(
        envvar="KOOP_WORKERS", min=0,
        help="start a local Dask cluster of this many worker processes (0: in process)")] = 0,
) -> None:
    """Simulate train and validation trajectories -> data/<entry>/trajectories.zarr.

    Drops are streamed to zarr chunk by chunk; the result is byte-identical in process, on a
    local cluster (--workers) or on a remote one (--scheduler; see docs/scale.md).
    """
    from koopcli.io import artefacts as a
    from koopcli.stages import simulate as stage

    p = _load(params, system, stage="simulate")
    out = out or a.trajectories_path(data_dir, system)
    with _writing(out):
        summary = stage.run(p, system, out, a.timing_path(data_dir, system, "simulate"),
                            scheduler=scheduler, workers=workers)
    print(
        f"wrote {out}: {summary['n_train']} train + {summary['n_val']} val trajectories, "
        f"{summary['n_steps']} samples each; {summary['left_domain']} left the domain "
        f"({summary['runner']})"
    )


@app.command("cluster-rbf")
@user_errors
def cluster_rbf(
    system: SystemOpt = "block",
    model: ModelOpt = "rbf",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    trajectories: PathOpt = None,
    out: PathOpt = None,
) -> None:
    """Fit the RBF set a model lifts with -> data/<entry>/rbf/<model>.zarr."""
    from koopcli.io import artefacts as a
    from koopcli.stages import cluster_rbf as stage

    p = _load(params, system, model, stage="cluster-rbf")
    out = out or a.rbf_path(data_dir, system, model)
    with _writing(out):
        s = stage.run(p, system, model, trajectories or a.trajectories_path(data_dir, system),
                      out)
    eps = ", ".join(f"{e:.3g}" for e in s["eps"])
    print(f"wrote {out}: {s['replicates']} set(s) of {s['n']} RBFs (eps {eps})")


@app.command()
@user_errors
def train(
    system: SystemOpt = "block",
    model: ModelOpt = "rbf",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    trajectories: PathOpt = None,
    rbf: PathOpt = None,
    out: PathOpt = None,
    history: PathOpt = None,
    base: PathOpt = None,
) -> None:
    """Fit a model (one member per replicate) -> data/<entry>/models/<model>.zarr.

    A multi-step model ``<base>_ms`` starts from ``<base>``'s artefact (``--base``,
    default data/<entry>/models/<base>.zarr)."""
    from koopcli.io import artefacts as a
    from koopcli.models import get_model
    from koopcli.stages import train as stage

    p = _load(params, system, model, stage="train")
    out = out or a.model_path(data_dir, system, model)
    spec = get_model(model)
    if rbf is None and spec.uses_rbf:
        rbf = a.rbf_path(data_dir, system, model)
    if base is None and spec.refines is not None:
        base = a.model_path(data_dir, system, spec.refines)
    with _writing(out):  # the checkpoint beside ``out`` too
        s = stage.run(
            p,
            system,
            model,
            trajectories or a.trajectories_path(data_dir, system),
            rbf,
            out,
            history or a.history_path(data_dir, system, model),
            a.timing_path(data_dir, system, f"train-{model}"),
            base,
        )
    radius = ", ".join("n/a" if r is None else f"{r:.4f}" for r in s["spectral_radius"])
    print(f"wrote {out}: {s['members']} member(s), lifted dimension {s['n_lift']}, spectral "
          f"radius {radius}, fit {s['fit_seconds']:.1f} s")


@app.command()
@user_errors
def evaluate(
    system: SystemOpt = "block",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    trajectories: PathOpt = None,
    out: PathOpt = None,
    metrics: PathOpt = None,
) -> None:
    """Prediction errors of every model of a study entry, paired (alias: eval)."""
    from koopcli.io import artefacts as a
    from koopcli.stages import evaluate as stage

    p = _load(params, system, stage="evaluate")
    metrics = metrics or a.metrics_path(data_dir, system)
    out = out or a.eval_path(data_dir, system)
    with _writing(out, metrics):
        summary = stage.run(
            p,
            system,
            data_dir,
            trajectories or a.trajectories_path(data_dir, system),
            out,
            metrics,
            a.timing_path(data_dir, system, "evaluate"),
        )
    best = sorted(
        (v["pose_nrmse"][stage.TO_END]["mean"], k)
        for k, v in summary["models"].items()
        if v["pose_nrmse"][stage.TO_END]["mean"] is not None
    )
    text = ", ".join(f"{k} {v:.4g}" for v, k in best)
    print(f"wrote {metrics}: pose normalised RMSE up to the end of each drop's task: {text}")


app.command("eval", help="Alias of evaluate.", hidden=False)(evaluate)


@app.command()
@user_errors
def export(
    system: SystemOpt = "block",
    model: ModelOpt = "rbf",
    format: Annotated[str, typer.Option("--format", "-f", help="npz or json")] = "npz",
    member: Annotated[int, typer.Option(min=0, help="which member (training seed)")] = 0,
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    model_path: PathOpt = None,
    trajectories: PathOpt = None,
    out: PathOpt = None,
) -> None:
    """A trained Koopman model (K, B, C, N, the lift) in a plain file for code without koop
    -> data/<entry>/export/<model>.<format> (layout: README, "Your own system")."""
    from koopcli.io import artefacts as a
    from koopcli.stages import export as stage

    p = _load(params, system, model, stage="export")
    model_path = model_path or a.model_path(data_dir, system, model)
    trajectories = trajectories or a.trajectories_path(data_dir, system)
    out = out or stage.export_path(data_dir, system, model, format)
    if format not in stage.FORMATS:
        from koopcli.errors import KoopError, did_you_mean

        raise KoopError(f"--format: {format!r} is not a format; choose one of "
                        f"{list(stage.FORMATS)}{did_you_mean(format, stage.FORMATS)}")
    stage.check_current(p, system, model, model_path, trajectories)
    with _writing(out):
        s = stage.run(model_path, out, format, member, trajectories)
    inputs = f", {s['n_input']} input(s)" if s["n_input"] else ""
    print(f"wrote {out}: {s['kind']} model, {s['n_state']} states lifted to {s['n_lift']} "
          f"({' + '.join(s['parts'])}){inputs}; member {member} of {s['n_members']}")


@app.command()
@user_errors
def report(
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out_dir: Annotated[Path, typer.Option(help="where report.html and report.md go")] = Path(
        "reports"
    ),
) -> None:
    """Self-contained HTML report and Markdown summary from whatever artefacts exist."""
    from koopcli.stages import report as stage

    p = _load(params, stage="report")
    written = stage.run(p, data_dir, out_dir)
    print("wrote " + ", ".join(str(w) for w in written))


@app.command("digest-code")
@user_errors
def digest_code(
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out: PathOpt = None,
) -> None:
    """Digest the code each stage family runs -> data/code/<family>.json.

    A family's code is measured from the source of the koopcli/ folder here: the modules its
    stage imports and the registry entries it looks up (koopcli/stages/code_digest.py). The
    stages of dvc.yaml depend on their family's file: a code change reruns the stages whose
    code it touched."""
    from koopcli.io import artefacts as a
    from koopcli.stages import code_digest as stage

    out = out or a.code_dir(data_dir)
    counts = stage.run(out, params)
    print(f"wrote {out}: {len(counts)} families, "
          + ", ".join(f"{name} {n}" for name, n in counts.items()) + " files")


@app.command("digest-params")
@user_errors
def digest_params(
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out: PathOpt = None,
) -> None:
    """Validate the params and write the keys each stage reads -> data/params/<stage>.json.

    The stages of dvc.yaml depend on their own file instead of declaring params keys: a
    params change reruns the stages whose keys it touched (koopcli/stages/params_digest.py)."""
    from koopcli.io import artefacts as a
    from koopcli.stages import params_digest as stage

    out = out or a.params_dir(data_dir)
    n = stage.run(params, out)
    print(f"wrote {out}: the params of {n} stages")


@app.command()
@user_errors
def status() -> None:
    """Which stages the next `dvc repro` reruns, and why, before anything runs.

    After an edit of params.yaml or of the code: each stage whose params keys changed (named),
    whose code changed (the files named), that reads the output of a stage that reruns, or
    that DVC reports changed (a data file, a missing output). Run where dvc.yaml is; reads
    params.yaml and data/params, data/code as the last `dvc repro` left them."""
    from koopcli.stages import status as stage

    print(stage.describe(stage.plan(Path.cwd(), Path("params.yaml"))))


@app.command("sweep-report")
@user_errors
def sweep_report(
    name: Annotated[str, typer.Option(help="sweep name: the folder under data/sweeps/")] = "sweep",
    entry: Annotated[str, typer.Option(help="study entry whose metrics.json is read")] = "block",
    out: Annotated[
        Path | None, typer.Option(help="output folder (default data/sweeps/<name>)")
    ] = None,
    exp_json: Annotated[Path | None, typer.Option(
        help="saved output of `dvc exp show --json` (default: run it here)")] = None,
    metric: Annotated[str, typer.Option(help="pose_nrmse or nrmse")] = "pose_nrmse",
    horizon: Annotated[str, typer.Option(help="horizon key: to_end, h10, ...")] = "to_end",
    model: Annotated[list[str] | None, typer.Option(help="only these models (repeat)")] = None,
) -> None:
    """Collect a DVC experiment sweep into error vs lifted dimension (JSON, CSV, PNG)."""
    from koopcli import sweep

    folder = out or sweep.SWEEPS_DIR / name
    summary, written = sweep.run(Path.cwd(), entry, name, folder, exp_json, metric, horizon,
                                 model or None)
    skipped = f", {len(summary.skipped)} skipped" if summary.skipped else ""
    print(f"wrote {', '.join(str(w) for w in written)}: {len(summary.experiments)} "
          f"experiments{skipped}; swept {', '.join(summary.swept) or 'nothing'}")


@app.command()
@user_errors
def control(
    control: Annotated[str | None, typer.Option(
        "--control", "-c",
        help="control block (a key of `control` in params.yaml, naming the entry it runs "
        "on)")] = None,
    system: Annotated[str | None, typer.Option(
        "--system", "-s", help="the control block named after this study entry (as "
        "--control)")] = None,
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out_dir: PathOpt = None,
    metrics: PathOpt = None,
) -> None:
    """Every controller of a control block's task in closed loop on its entry's true system
    (Koopman MPC on the trained models, the task's feedback and ceiling) ->
    data/<control>/control/, control_metrics.json."""
    from koopcli.errors import ParamsError, did_you_mean
    from koopcli.io import artefacts as a
    from koopcli.params import load_raw
    from koopcli.stages import contract
    from koopcli.stages import control as stage

    if control is not None and system is not None and control != system:
        raise ParamsError(f"--control {control} and --system {system}: name one control "
                          "block")
    name = control or system
    raw = load_raw(params)
    blocks = raw.get("control") if isinstance(raw, dict) else None
    blocks = blocks if isinstance(blocks, dict) else {}
    if name is None or name not in blocks:
        option = "--system" if control is None and system is not None else "--control"
        what = "name a control block" if name is None else f"{name!r} is not a control block"
        choices = sorted(blocks) or f"none ({params} has no control section)"
        guess = "" if name is None else did_you_mean(name, blocks)
        raise ParamsError(f"{option}: {what}; choose one of {choices}{guess}")
    entry = contract.control_entry(raw, name)
    p = _load(params, entry, stage="control", control=name)
    p.control(name)
    out_dir = out_dir or stage.control_dir(data_dir, name)
    metrics = metrics or stage.control_metrics_path(data_dir, name)
    with _writing(out_dir, metrics):
        s = stage.run(p, name, data_dir, out_dir, metrics,
                      a.timing_path(data_dir, name, "control"))
    rows = s["results"].headline(s["solve_times"])  # the task's own headline metric
    print(f"wrote {out_dir}, {metrics}: " + "; ".join(rows))


@app.command("params")
@user_errors
def params_(
    params: ParamsOpt = Path("params.yaml"),
    section: Annotated[str | None, typer.Argument(
        help="a dotted section to show, e.g. train.peg.dkn")] = None,
) -> None:
    """Every param a stage reads, resolved: params.yaml plus the code defaults it leaves out,
    each with what it means and its unit (the comments; the output is YAML).

    A key shown here but absent from params.yaml is swept with a leading +, as in
    `dvc exp run -S '+train.peg.dkn.lr=3e-4'`.
    """
    from koopcli.params import lookup, render

    p = _load(params)
    node, doc = lookup(p.resolved(), p.descriptions(), section)
    print("\n".join(render(node, doc)))


@app.command("list")
@user_errors
def list_(params: ParamsOpt = Path("params.yaml")) -> None:
    """The registries (systems, dictionaries, models, control tasks) and the study entries
    and control blocks of the params."""
    from koopcli.models import MODELS
    from koopcli.observables import DICTIONARIES
    from koopcli.params import plain_doc
    from koopcli.systems import MODULES, TASKS

    width = max(len(n) for n in (*MODULES, *DICTIONARIES, *MODELS)) + 2
    print("systems (simulate.<entry> picks one through `systems`):")
    for name, cls in MODULES.items():
        print(f"  {name:<{width}}{plain_doc(cls.__doc__)}")
    print("dictionaries (observables a lift is built from):")
    for name, cls in DICTIONARIES.items():
        print(f"  {name:<{width}}{plain_doc(cls.__doc__)}")
    print("models (`models`, or `rbf_models` for those that lift with an RBF set):")
    for name, spec in MODELS.items():
        print(f"  {name:<{width}}{spec.role:<10}{spec.description}")
    print("control tasks (`control.<name>.task`, on a study entry of the system named):")
    for name, task in TASKS.items():
        about = plain_doc(task.__doc__).split("; see the module docstring")[0].rstrip(".")
        print(f"  {name:<{width}}{task.system:<10}{about}")
    if params.is_file():
        p = _load(params)
        entries = ", ".join(f"{k} ({v})" for k, v in p.systems.items())
        models = dict.fromkeys(m for e in p.systems for m in p.models_of(e))
        print(f"study in {params}: entries {entries}; models {', '.join(models)}")
        blocks = ", ".join(f"{n} ({p.control(n).task} on {p.control_entry(n)})"
                           for n in p.top.control)
        if blocks:
            print(f"control blocks: {blocks}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
