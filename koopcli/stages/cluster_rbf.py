"""Stage ``cluster-rbf``: the RBF set a model lifts with, fitted on the training states.

One set per (study entry, model in ``rbf_models``), params ``cluster_rbf.<entry>.<model>``,
written to ``data/<entry>/rbf/<model>.zarr`` with one member per replicate; a placement
``contact`` clusters the samples the system marks as switching (contact).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.io.artefacts import build_system, read_trajectories, write_rbf
from koopcli.observables.rbf import Rbf
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import say
from koopcli.seeding import rng_for
from koopcli.stages.contract import takes_params
from koopcli.stages.freshness import check_trajectories

PARAMS_KEYS = ("seed", "cluster_rbf.{entry}.{model}")
"""The params keys ``run`` reads (``koopcli.stages.contract``)."""
UPSTREAM_KEYS = ("systems.{entry}", "simulate.{entry}")
"""Read only to refuse trajectories simulated with other params (their artefact changes
with them, and it is a DVC dependency of the stage)."""


@takes_params(PARAMS_KEYS, UPSTREAM_KEYS)
def run(
    params: Params, entry: str, model: str, trajectories: Path, out: Path
) -> dict[str, Any]:
    config = params.rbf_set(entry, model)
    data = read_trajectories(trajectories, entry)
    check_trajectories(params, entry, data)
    sim = build_system(data)
    train = data.train
    inside = np.arange(train.x.shape[1])[None, :] < train.length()[:, None]
    samples = train.x[inside]
    focus = sim.focus_mask(train.x, train.per_sample)[inside]
    members = []
    try:
        for r in range(config.replicates):
            say(f"{config.placement} placement: {config.n_centers} RBFs for {entry}/{model} "
                f"(replicate {r + 1} of {config.replicates})")
            rng = rng_for(params.seed, "cluster-rbf", entry, model, str(r))
            members.append(Rbf(config).fit(samples, rng, focus))
    except ValueError as exc:
        raise KoopError(f"cluster_rbf.{entry}.{model}: {exc}") from None
    attrs = {
        "entry": entry,
        "model": model,
        "params": dump(config),
        "seed": params.seed,
        "inputs": {"trajectories": data.fingerprint},
        "fingerprint": fingerprint("cluster-rbf", params.seed, entry, model, dump(config),
                                   data.fingerprint),
    }
    write_rbf(out, members, attrs)
    return {"n": config.n_centers, "replicates": config.replicates,
            "eps": [m.eps for m in members]}
