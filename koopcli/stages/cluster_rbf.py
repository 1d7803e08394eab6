"""Stage ``cluster-rbf``: k-means RBF centres on the training states (scaled).

Writes three centre sets: ``kmeans`` (the EDMD-RBF model's, ``n_centers``), ``combined``
(the combined DKN+RBF model's, ``n_centers_combined``) and ``uniform`` (``n_centers``
drawn uniformly in the data box, the baseline placement).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.io.artefacts import read_trajectories, write_rbf
from koopcli.observables.rbf import (
    RbfFeatures,
    StateScaling,
    default_eps,
    kmeans_centers,
    uniform_centers,
)
from koopcli.params import Params, dump, fingerprint
from koopcli.progress import say
from koopcli.seeding import int_seed_for, rng_for


def _eps(value: float | str, centers: np.ndarray, scaling: StateScaling) -> tuple[float, str]:
    if isinstance(value, str):
        return default_eps(centers, scaling, value), value  # type: ignore[arg-type]
    return float(value), "fixed"


def run(params: Params, system: str, trajectories: Path, out: Path) -> dict[str, Any]:
    config = params.clustering(system)
    data = read_trajectories(trajectories, system)
    samples = data.train.x.reshape(-1, data.train.x.shape[-1])
    rng = rng_for(params.seed, "cluster-rbf", system)
    if samples.shape[0] > config.max_samples:
        samples = samples[rng.choice(samples.shape[0], config.max_samples, replace=False)]
    scaling = StateScaling.fit(samples)
    seed = int_seed_for(params.seed, "kmeans", system)
    sets: dict[str, RbfFeatures] = {}
    rules: dict[str, str] = {}
    try:
        plan = (
            ("kmeans", config.n_centers, config.eps),
            ("combined", config.n_centers_combined, config.eps_combined),
        )
        for name, n_centers, eps in plan:
            say(f"k-means: {n_centers} centres for the {name} set of {system}")
            centers = kmeans_centers(samples, n_centers, scaling, seed, config.kmeans_n_init)
            eps_value, rules[name] = _eps(eps, centers, scaling)
            sets[name] = RbfFeatures(centers=centers, scaling=scaling, eps=eps_value)
    except ValueError as exc:
        raise KoopError(f"cluster_rbf.{system}: {exc}") from None
    uniform = uniform_centers(samples, config.n_centers, rng)
    sets["uniform"] = RbfFeatures(centers=uniform, scaling=scaling, eps=sets["kmeans"].eps)
    attrs = {
        "system": system,
        "params": dump(config),
        "eps_rules": rules,
        "inputs": {"trajectories": data.fingerprint},
        "fingerprint": fingerprint("cluster-rbf", params.seed, dump(config), data.fingerprint),
    }
    write_rbf(out, sets, attrs)
    return {name: {"n": feats.n_rbf, "eps": feats.eps} for name, feats in sets.items()}
