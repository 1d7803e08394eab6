"""Dynamical systems, one module each, looked up by name in ``SYSTEMS``."""

from __future__ import annotations

from koopcli.systems.base import SimulationConfig, SimulationResult, System
from koopcli.systems.block import SlidingBlock
from koopcli.systems.mujoco import MujocoScene
from koopcli.systems.peg import Peg
from koopcli.systems.recorded import Recorded

SYSTEMS: dict[str, type[System]] = {
    SlidingBlock.name: SlidingBlock,
    Peg.name: Peg,
    MujocoScene.name: MujocoScene,
}

RECORDED: dict[str, type[System]] = {Recorded.name: Recorded}
"""Systems whose trajectories are imported from files, not simulated: ``koop simulate``
imports them (``koopcli.systems.recorded.importer``); they draw no initial states."""

MODULES: dict[str, type[System]] = {**SYSTEMS, **RECORDED}
"""Every module a study entry may name (``systems: {<entry>: <module>}``)."""


def get_system(name: str) -> type[System]:
    """The system class registered as ``name``; the error lists the valid names."""
    try:
        return MODULES[name]
    except KeyError:
        raise KeyError(f"unknown system {name!r}; choose one of {sorted(MODULES)}") from None


__all__ = ["MODULES", "RECORDED", "SYSTEMS", "SimulationConfig", "SimulationResult", "System",
           "get_system"]
