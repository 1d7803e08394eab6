"""Stage ``simulate``: draw initial states, integrate, mark the task windows, split
train/val by trajectory."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from koopcli.io.artefacts import Split, write_timing, write_trajectories
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import progress_bar
from koopcli.seeding import rng_for
from koopcli.systems import get_system


def simulation_fingerprint(params: Params, entry: str) -> str:
    module = params.module(entry)
    return fingerprint("simulate", module, params.seed, dump(params.simulation(entry)))


def run(params: Params, entry: str, out: Path, timing: Path | None = None) -> dict[str, Any]:
    """Simulate ``n_train + n_val`` trajectories of study entry ``entry`` into ``out``."""
    config = params.simulation(entry)
    module = params.module(entry)
    sim = get_system(module)(config)
    # the stream is the module's, so a variant with equal params gives equal drops
    rng = rng_for(params.seed, "simulate", module)
    x0 = sim.sample_initial_states(config.n_train + config.n_val, rng)
    t = config.time_grid()
    started = time.perf_counter()
    with progress_bar(f"simulate {entry}", total=x0.shape[0]) as advance:
        result = sim.simulate(x0, t, progress=advance)
    seconds = time.perf_counter() - started
    per_trajectory = {**result.per_trajectory, **sim.task_windows(result)}

    def split(rows: slice) -> Split:
        return Split(
            t=result.t,
            x=result.x[rows],
            per_sample={k: v[rows] for k, v in result.per_sample.items()},
            per_trajectory={k: v[rows] for k, v in per_trajectory.items()},
        )

    train, val = split(slice(0, config.n_train)), split(slice(config.n_train, None))
    attrs = {
        "system": module,
        "entry": entry,
        "state_names": list(sim.state_names),
        "state_units": list(sim.state_units),
        "dt": float(config.dt),
        "params": dump(config),
        "seed": params.seed,
        "system_attrs": sim.attrs(),
        "fingerprint": simulation_fingerprint(params, entry),
    }
    write_trajectories(out, train, val, attrs)
    if timing is not None:
        write_timing(timing, {"stage": f"simulate@{entry}", "simulate_seconds": seconds,
                              "trajectories_per_second": x0.shape[0] / max(seconds, 1e-9)})
    return {
        "n_train": config.n_train,
        "n_val": config.n_val,
        "n_steps": int(t.size),
        "left_domain": int(per_trajectory["left_domain"].sum()),
    }
