"""Stage ``simulate``: draw initial states, integrate, split train/val by trajectory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from koopcli.io.artefacts import Split, write_trajectories
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import progress_bar
from koopcli.seeding import rng_for
from koopcli.systems import get_system


def simulation_fingerprint(params: Params, system: str) -> str:
    return fingerprint("simulate", system, params.seed, dump(params.simulation(system)))


def run(params: Params, system: str, out: Path) -> dict[str, Any]:
    """Simulate ``n_train + n_val`` trajectories of ``system`` and write them to ``out``."""
    config = params.simulation(system)
    sim = get_system(system)(config)
    rng = rng_for(params.seed, "simulate", system)
    x0 = sim.sample_initial_states(config.n_train + config.n_val, rng)
    t = config.time_grid()
    with progress_bar(f"simulate {system}", total=x0.shape[0]) as advance:
        result = sim.simulate(x0, t, progress=advance)

    def split(rows: slice) -> Split:
        return Split(
            t=result.t,
            x=result.x[rows],
            per_sample={k: v[rows] for k, v in result.per_sample.items()},
            per_trajectory={k: v[rows] for k, v in result.per_trajectory.items()},
        )

    train, val = split(slice(0, config.n_train)), split(slice(config.n_train, None))
    attrs = {
        "system": system,
        "state_names": list(sim.state_names),
        "state_units": list(sim.state_units),
        "dt": float(config.dt),
        "params": dump(config),
        "seed": params.seed,
        "system_attrs": sim.attrs(),
        "fingerprint": simulation_fingerprint(params, system),
    }
    write_trajectories(out, train, val, attrs)
    return {"n_train": config.n_train, "n_val": config.n_val, "n_steps": int(t.size)}
