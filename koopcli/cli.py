"""The ``koop`` command line: one thin command per pipeline stage.

Each command resolves paths, loads params and forwards to ``koopcli.stages.<stage>.run``.
Heavy imports (numpy, zarr, torch) happen inside the commands so ``koop --help`` is fast.
A ``KoopError`` becomes one ``error: ...`` line on stderr and exit code 2.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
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
)

F = TypeVar("F", bound=Callable[..., Any])

ParamsOpt = Annotated[Path, typer.Option("--params", "-p", help="params file")]
SystemOpt = Annotated[
    str, typer.Option("--system", "-s", help="study entry (a key of `systems` in params.yaml)")
]
ModelOpt = Annotated[
    str, typer.Option("--model", "-m", help="model family (listed in `models` or `rbf_models`)")
]
DataOpt = Annotated[Path, typer.Option("--data-dir", help="root of the default artefact paths")]
PathOpt = Annotated[Path | None, typer.Option(help="override the default path")]


def _fail(message: str) -> None:
    for line in message.splitlines() or [message]:
        print(f"error: {line}", file=sys.stderr)
    raise typer.Exit(2)


def user_errors(func: F) -> F:
    """Turn ``KoopError`` (bad params, paths, artefacts) into exit code 2 with one line each."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from koopcli.errors import KoopError

        try:
            return func(*args, **kwargs)
        except KoopError as exc:
            _fail(str(exc))
        except OSError as exc:
            # unwritable or missing folders, a file where a folder should be, a full disk
            where = exc.filename or "(a path)"
            _fail(f"{where}: {exc.strerror or exc}")
        except KeyboardInterrupt:
            print("interrupted; completed artefacts were left as they were", file=sys.stderr)
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def _load(params: Path, entry: str | None = None, model: str | None = None) -> Any:
    from koopcli.errors import ParamsError
    from koopcli.params import load_params

    p = load_params(params)
    if entry is not None and entry not in p.systems:
        raise ParamsError(f"--system: {entry!r} is not a study entry; choose one of "
                          f"{sorted(p.systems)}")
    if model is not None and model not in p.all_models:
        raise ParamsError(f"--model: {model!r} is not in the study; choose one of "
                          f"{list(p.all_models)}")
    return p


@app.command()
@user_errors
def simulate(
    system: SystemOpt = "block",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out: PathOpt = None,
) -> None:
    """Simulate train and validation trajectories -> data/<entry>/trajectories.zarr."""
    from koopcli.io import artefacts as a
    from koopcli.stages import simulate as stage

    p = _load(params, system)
    out = out or a.trajectories_path(data_dir, system)
    summary = stage.run(p, system, out, a.timing_path(data_dir, system, "simulate"))
    print(
        f"wrote {out}: {summary['n_train']} train + {summary['n_val']} val trajectories, "
        f"{summary['n_steps']} samples each; {summary['left_domain']} left the domain"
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

    p = _load(params, system, model)
    out = out or a.rbf_path(data_dir, system, model)
    s = stage.run(p, system, model, trajectories or a.trajectories_path(data_dir, system), out)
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
) -> None:
    """Fit a model (one member per replicate) -> data/<entry>/models/<model>.zarr."""
    from koopcli.io import artefacts as a
    from koopcli.models import get_model
    from koopcli.stages import train as stage

    p = _load(params, system, model)
    out = out or a.model_path(data_dir, system, model)
    if rbf is None and get_model(model).uses_rbf:
        rbf = a.rbf_path(data_dir, system, model)
    s = stage.run(
        p,
        system,
        model,
        trajectories or a.trajectories_path(data_dir, system),
        rbf,
        out,
        history or a.history_path(data_dir, system, model),
        a.timing_path(data_dir, system, f"train-{model}"),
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

    p = _load(params, system)
    metrics = metrics or a.metrics_path(data_dir, system)
    summary = stage.run(
        p,
        system,
        data_dir,
        trajectories or a.trajectories_path(data_dir, system),
        out or a.eval_path(data_dir, system),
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
def report(
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out_dir: Annotated[Path, typer.Option(help="where report.html and report.md go")] = Path(
        "reports"
    ),
) -> None:
    """Self-contained HTML report and Markdown summary from whatever artefacts exist."""
    from koopcli.stages import report as stage

    p = _load(params)
    written = stage.run(p, data_dir, out_dir)
    print("wrote " + ", ".join(str(w) for w in written))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
