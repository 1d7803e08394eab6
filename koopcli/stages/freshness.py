"""Is an artefact current? Each reader checks what it loads against the params it runs with.

An artefact is stale when it was made from other upstream data (its recorded input
fingerprints differ from the artefacts on disk) or with other params of its own (its
recorded params, stride or seed differ from params.yaml). Either way the reader refuses it
with the command that remakes it, instead of silently using it.

A stage declares the keys of its upstream artefacts it reads here as ``UPSTREAM_KEYS``
(``koopcli.stages.contract``); these checks read them through :func:`_checking`, and only
these may: a stage that reads them itself must list them in its ``PARAMS_KEYS``.
"""

from __future__ import annotations

from typing import Any

from koopcli.errors import ArtefactError, koop_command
from koopcli.params import Params, dump, fingerprint


def _checking(params: Any) -> Any:
    """The view of ``params`` that also holds the keys a stage reads to check its upstream
    artefacts (a stage's ``UPSTREAM_KEYS``); plain :class:`Params` as they are."""
    upstream = getattr(params, "upstream", None)
    return upstream() if callable(upstream) else params


def simulation_fingerprint(params: Params, entry: str) -> str:
    """What a trajectory set of ``entry`` made with ``params`` records as its fingerprint.

    The per-drop streams are keyed by the entry (issue 21), so the entry is part of it: a
    set simulated under another entry's name, or with the module-keyed streams of before,
    is stale."""
    module = params.module(entry)
    return fingerprint("simulate", module, params.seed, dump(params.simulation(entry)),
                       {"streams": entry})


def check_trajectories(params: Params, entry: str, data: Any) -> None:
    """``data`` (a ``TrajectorySet``) was simulated with the current ``simulate.<entry>``."""
    if data.params_fingerprint != simulation_fingerprint(_checking(params), entry):
        raise ArtefactError(
            f"{data.path}: stale, it was simulated with other simulate.{entry} params (or "
            f"seed) than the params file holds; rerun {koop_command('simulate', '--system', entry)}"
        )


def _upstream(path: Any, what: str, recorded: Any, current: str, rerun: str) -> None:
    if recorded != current:
        raise ArtefactError(
            f"{path}: stale, it was made from another {what} than the one on disk; "
            f"rerun {rerun}"
        )


def check_rbf(params: Params, entry: str, model: str, rbf_set: Any, data_fingerprint: str
              ) -> None:
    """RBF set ``rbf_set`` was fitted on the trajectories whose content fingerprint is
    ``data_fingerprint``, with the current ``cluster_rbf`` params."""
    params = _checking(params)
    rerun = koop_command("cluster-rbf", "--system", entry, "--model", model)
    _upstream(rbf_set.path, "trajectory set", rbf_set.attrs["inputs"].get("trajectories"),
              data_fingerprint, rerun)
    own = dump(params.rbf_set(entry, model))
    if rbf_set.attrs.get("params") != own or rbf_set.attrs.get("seed") != params.seed:
        raise ArtefactError(
            f"{rbf_set.path}: stale, it was fitted with other cluster_rbf.{entry}.{model} "
            f"params (or seed) than the params file holds; rerun {rerun}"
        )


def check_model(params: Params, entry: str, model: str, loaded: Any, data: Any) -> None:
    """Model ``loaded`` was trained on ``data`` with the current ``train`` params."""
    params = _checking(params)
    rerun = koop_command("train", "--system", entry, "--model", model)
    _upstream(loaded.path, "trajectory set", loaded.attrs["inputs"].get("trajectories"),
              data.fingerprint, rerun)
    own = dump(params.model_config_for(entry, model))
    if (loaded.attrs.get("params") != own or loaded.attrs.get("stride") != params.stride(entry)
            or loaded.attrs.get("seed") != params.seed):
        raise ArtefactError(
            f"{loaded.path}: stale, it was trained with other train.{entry}.{model} params "
            f"(or stride, or seed) than the params file holds; rerun {rerun}"
        )


def evaluation_fingerprint(params: Params, entry: str, inputs: dict[str, str]) -> str:
    """What an evaluation of ``entry`` with ``params`` from ``inputs`` records."""
    return fingerprint("evaluate", entry, params.seed, dump(params.evaluate),
                       params.stride(entry), list(params.models_of(entry)), inputs)
