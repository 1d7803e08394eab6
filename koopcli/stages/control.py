"""Stage ``control``: every controller of a control block's task in closed loop on the true
simulator, on the same held-out tasks.

A control block ``control.<name>`` names the study ``entry`` it runs on (whose trajectories
record inputs, ``simulate.<entry>.excitation``) and its ``task``; one entry may carry several
blocks (the peg's insertion in flight and decided in contact). For block ``name``:

1. the task ``control.<name>.task`` (:data:`koopcli.systems.TASKS`, provided by the entry's
   system: the block's tracking, the peg's insertions), checked against the entry;
2. the Koopman models ``control.<name>.models`` as the train stage fitted them on the
   entry's excitation (``data/<entry>/models/<model>.zarr``, member 0; refused if stale or
   without ``B``);
3. :func:`koopcli.control.runner.run_task`: each model's open-loop error on the validation
   runs with their recorded inputs, the held-out and tuning tasks, the tuning, every
   controller of :data:`koopcli.control.controllers.CONTROLLERS` on the same held-out tasks
   at the models' step, and the paired comparisons.

Writes ``data/<name>/control/<controller>.zarr`` (the task's arrays; byte-stable, no wall
times), ``data/<name>/control_metrics.json`` (validated against the task's schema, no wall
times) and the solve times to the timing file, outside DVC's outputs. A block named after
its entry (``control.peg_u: {entry: peg_u}``) writes beside the entry's own artefacts.
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path
from typing import Any

from koopcli.control.controllers import ControllerSpec
from koopcli.control.runner import Validation, run_task
from koopcli.control.task import ControlTask, Streams
from koopcli.errors import ParamsError
from koopcli.io.artefacts import (  # noqa: F401 - path helpers re-exported for callers
    TrajectorySet,
    control_dir,
    control_metrics_path,
    control_path,
    model_path,
    read_model,
    read_trajectories,
    trajectories_path,
    write_timing,
)
from koopcli.io.store import write_file_atomic, write_group
from koopcli.metrics import json_safe
from koopcli.models import LinearKoopman
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import say
from koopcli.stages.contract import takes_params
from koopcli.stages.freshness import check_model, check_trajectories
from koopcli.systems import get_system, get_task

PARAMS_KEYS = ("seed", "systems.{entry}", "models", "rbf_models", "multistep", "bilinear",
               "simulate.{entry}", "train.{entry}", "control.{control}")
"""The params keys ``run`` reads (``koopcli.stages.contract``; ``{control}`` is the block's
name, ``{entry}`` the entry it names): the task's block, the entry's system and simulation
(the plant and its tasks), the study's model lists (the task's models must be the entry's),
and the entry's training params (the stride sets the control interval; each model artefact
is checked current against its block)."""

# --- inputs ------------------------------------------------------------------------------


def task_for(params: Params, name: str) -> tuple[type[ControlTask], Any, Any]:
    """The task class of control block ``name``, its params and its entry's system, checked
    to fit together: the task runs on the entry's system, the entry records inputs, the task
    accepts the system's params, and every model is one of the entry's."""
    cfg = params.control(name)
    entry = params.control_entry(name)
    task = get_task(cfg.task)
    module = params.module(entry)
    if task.system != module:
        raise ParamsError(f"control.{name}.task: {cfg.task!r} needs a {task.system} entry, "
                          f"not {module!r} ({entry})")
    sim = params.simulation(entry)
    if sim.excitation is None:
        raise ParamsError(f"control.{name}: simulate.{entry} records no inputs; add "
                          f"simulate.{entry}.excitation so the models learn a B")
    system = get_system(module)(sim)
    task.check(cfg, system, name)
    for model in cfg.models:
        if model not in params.models_of(entry):
            raise ParamsError(f"control.{name}.models: {model!r} is not a model of {entry} "
                              f"({', '.join(params.models_of(entry))})")
    return task, cfg, system


def load_models(params: Params, entry: str, cfg: Any, data_dir: Path, data: TrajectorySet,
                system: Any, block: str | None = None
                ) -> tuple[dict[str, LinearKoopman], dict[str, str]]:
    """Member 0 of each of ``cfg.models`` of ``entry``, checked current for the trajectories
    ``data``, to have an input matrix and to take the system's inputs; and each model
    artefact's fingerprint. ``block``: the control block's name in messages (default the
    entry)."""
    where = f"control.{block or entry}.models"
    out, fingerprints = {}, {}
    for name in cfg.models:
        loaded = read_model(model_path(data_dir, entry, name), entry, name)
        check_model(params, entry, name, loaded, data)
        member = loaded.members[0]
        if not isinstance(member, LinearKoopman) or member.B is None:
            raise ParamsError(f"{where}: {name!r} has no input matrix B "
                              "(a yardstick that ignores the input); name a Koopman model")
        if member.n_input != system.n_input:
            raise ParamsError(f"{where}: {name!r} has {member.n_input} inputs; "
                              f"the {system.name} takes ({', '.join(system.input_names)})")
        out[name] = member
        fingerprints[name] = str(loaded.attrs["fingerprint"])
    return out, fingerprints


# --- the stage ---------------------------------------------------------------------------


def _one_blas_thread(fn: Any) -> Any:
    """Run ``fn`` with BLAS on one thread: the closed loops are small products beside the
    numba simulator's threads, and several BLAS threads per product only oversubscribe the
    cores (a bilinear MPC step took 9.4 ms with them, 5.3 ms without). The solve times are
    then one core's, as in ``benchmarks/control.md``."""

    @functools.wraps(fn)
    def inner(*args: Any, **kwargs: Any) -> Any:
        from threadpoolctl import threadpool_limits  # scikit-learn's dependency

        with threadpool_limits(1, user_api="blas"):
            return fn(*args, **kwargs)

    return inner


@takes_params(PARAMS_KEYS)
@_one_blas_thread
def run(
    params: Params,
    control: str,
    data_dir: Path,
    out_dir: Path,
    metrics_out: Path,
    timing: Path,
) -> dict[str, Any]:
    """Control runs of control block ``control`` on its entry's trained models under
    ``data_dir``.

    Returns ``metrics`` (what ``control_metrics.json`` holds), ``results`` (the same, typed:
    the task's ``Results``; ``results.headline(solve_times)`` is one line per controller),
    ``solve_times`` and ``walls`` (what the timing file holds)."""
    task_class, cfg, system = task_for(params, control)
    entry = params.control_entry(control)
    data = read_trajectories(trajectories_path(data_dir, entry), entry)
    check_trajectories(params, entry, data)
    stride = params.stride(entry)
    dt = float(data.attrs["dt"]) * stride
    if cfg.run_duration < 2 * dt:
        raise ParamsError(f"control.{control}.run_duration: {cfg.run_duration} s holds fewer "
                          f"than 2 control intervals of {dt:g} s")
    models, model_fps = load_models(params, entry, cfg, data_dir, data, system, control)
    # the held-out tasks of a block named after its entry draw from the entry's streams, as
    # they always have; another block on the entry draws from its own
    task = task_class(cfg, system, dt=dt, entry=control, streams=Streams(params.seed, control),
                      stride=stride)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    try:
        val = data.val.strided(stride)
    except ValueError as exc:
        raise ParamsError(f"train.{entry}.stride: {exc}") from None
    inputs = {"trajectories": data.fingerprint,
              **{f"model:{n}": fp for n, fp in model_fps.items()}}
    named = () if control == entry else (control,)  # a block named after its entry: as before
    fp = fingerprint("control", params.seed, entry, dump(cfg), dump(params.simulation(entry)),
                     stride, inputs, *named)
    provenance = {"entry": entry, "params": dump(cfg), "seed": params.seed, "inputs": inputs,
                  "fingerprint": fp}

    def write(spec: ControllerSpec, arrays: dict[str, Any]) -> None:
        write_group(out_dir / f"{spec.name}.zarr", "control", arrays,
                    {"entry": entry, "controller": spec.name, "label": spec.label,
                     "params": provenance["params"], "seed": params.seed, "inputs": inputs,
                     "fingerprint": fp, **task.artefact_attrs()},
                    finite=False)  # a run holds NaN after it stopped or its plant failed

    outcome = run_task(task, models, Validation(val.x, val.u, val.t), write=write,
                       say=lambda line: say(f"control {control}: {line}"))
    metrics = json_safe(provenance | outcome.metrics)
    results = task_class.Results.model_validate(metrics)  # the schema is the contract
    write_file_atomic(metrics_out, json.dumps(metrics, indent=1, sort_keys=True) + "\n")
    walls = outcome.walls | {"stage_s": time.perf_counter() - t_start}
    write_timing(timing, {"stage": "control", "entry": entry, "fingerprint": fp,
                          "walls": walls, "solve_times": outcome.solve_times})
    return {"metrics": metrics, "results": results, "solve_times": outcome.solve_times,
            "walls": walls}
