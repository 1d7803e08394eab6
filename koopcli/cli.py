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
SystemOpt = Annotated[str, typer.Option("--system", "-s", help="system name (block, peg)")]
ModelOpt = Annotated[
    str, typer.Option("--model", "-m", help="model family (rbf, rbf_uniform, dkn, combined)")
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
            _fail(f"{where}: {exc.strerror or exc}; check the paths given (--data-dir, --out)")
        except KeyboardInterrupt:
            print("interrupted; completed artefacts were left as they were", file=sys.stderr)
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def _load(params: Path, system: str | None = None, model: str | None = None) -> Any:
    from koopcli.errors import ParamsError
    from koopcli.models import MODELS
    from koopcli.params import load_params
    from koopcli.systems import SYSTEMS

    if system is not None and system not in SYSTEMS:
        raise ParamsError(f"--system: unknown system {system!r}; choose one of {sorted(SYSTEMS)}")
    if model is not None and model not in MODELS:
        raise ParamsError(f"--model: unknown model {model!r}; choose one of {sorted(MODELS)}")
    return load_params(params)


@app.command()
@user_errors
def simulate(
    system: SystemOpt = "block",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    out: PathOpt = None,
) -> None:
    """Simulate train and validation trajectories -> data/<system>/trajectories.zarr."""
    from koopcli.io import artefacts as a
    from koopcli.stages import simulate as stage

    p = _load(params, system)
    out = out or a.trajectories_path(data_dir, system)
    summary = stage.run(p, system, out)
    print(
        f"wrote {out}: {summary['n_train']} train + {summary['n_val']} val trajectories, "
        f"{summary['n_steps']} samples each"
    )


@app.command("cluster-rbf")
@user_errors
def cluster_rbf(
    system: SystemOpt = "block",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    trajectories: PathOpt = None,
    out: PathOpt = None,
) -> None:
    """Place RBF centres by k-means on the training states -> data/<system>/rbf.zarr."""
    from koopcli.io import artefacts as a
    from koopcli.stages import cluster_rbf as stage

    p = _load(params, system)
    out = out or a.rbf_path(data_dir, system)
    summary = stage.run(p, system, trajectories or a.trajectories_path(data_dir, system), out)
    sets = ", ".join(f"{k}: {v['n']} (eps {v['eps']:.3g})" for k, v in summary.items())
    print(f"wrote {out}: {sets}")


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
    """Fit a Koopman model -> data/<system>/models/<model>.zarr."""
    from koopcli.io import artefacts as a
    from koopcli.stages import train as stage

    p = _load(params, system, model)
    out = out or a.model_path(data_dir, system, model)
    summary = stage.run(
        p,
        system,
        model,
        trajectories or a.trajectories_path(data_dir, system),
        rbf or a.rbf_path(data_dir, system),
        out,
        history or a.history_path(data_dir, system, model),
    )
    print(
        f"wrote {out}: lifted dimension {summary['n_lift']}, spectral radius "
        f"{summary['spectral_radius']:.4f}, fit {summary['fit_seconds']:.1f} s"
    )


@app.command()
@user_errors
def evaluate(
    system: SystemOpt = "block",
    model: ModelOpt = "rbf",
    params: ParamsOpt = Path("params.yaml"),
    data_dir: DataOpt = Path("data"),
    trajectories: PathOpt = None,
    model_file: PathOpt = None,
    out: PathOpt = None,
    metrics: PathOpt = None,
    plots: PathOpt = None,
) -> None:
    """Multi-step prediction error on the validation trajectories (alias: eval)."""
    from koopcli.io import artefacts as a
    from koopcli.stages import evaluate as stage

    p = _load(params, system, model)
    metrics = metrics or a.metrics_path(data_dir, system, model)
    summary = stage.run(
        p,
        system,
        model,
        trajectories or a.trajectories_path(data_dir, system),
        model_file or a.model_path(data_dir, system, model),
        out or a.eval_path(data_dir, system, model),
        metrics,
        plots or a.plots_path(data_dir, system, model),
    )
    horizons = ", ".join(
        f"h={h}: {v['nrmse']:.4g}" if v["nrmse"] is not None else f"h={h}: inf"
        for h, v in summary["horizons"].items()
    )
    print(
        f"wrote {metrics}: normalised RMSE {horizons}; spectral radius "
        f"{summary['spectral_radius']:.4f}"
    )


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
