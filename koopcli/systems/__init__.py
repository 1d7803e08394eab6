"""Dynamical systems, one module each, looked up by name in ``SYSTEMS``.

Each line names where the system's class lives; the module is imported on lookup, so a
stage of the block never loads the peg's compiled kernels. A new system is one module and
one line here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from koopcli.registry import Registry

if TYPE_CHECKING:
    from koopcli.systems.base import System

SYSTEMS: Registry[type[System]] = Registry({
    "block": "koopcli.systems.block:SlidingBlock",
    "peg": "koopcli.systems.peg.system:Peg",
    "mujoco": "koopcli.systems.mujoco:MujocoScene",
})

RECORDED: Registry[type[System]] = Registry({"recorded": "koopcli.systems.recorded:Recorded"})
"""Systems whose trajectories are imported from files, not simulated: ``koop simulate``
imports them (``koopcli.systems.recorded.importer``); they draw no initial states."""

MODULES: Registry[type[System]] = SYSTEMS | RECORDED
"""Every module a study entry may name (``systems: {<entry>: <module>}``)."""

_BASE = ("SimulationConfig", "SimulationResult", "System")


def get_system(name: str) -> type[System]:
    """The system class registered as ``name``; the error lists the valid names."""
    try:
        return MODULES[name]
    except KeyError:
        raise KeyError(f"unknown system {name!r}; choose one of {sorted(MODULES)}") from None


def __getattr__(name: str) -> Any:
    if name in _BASE:
        from koopcli.systems import base

        return getattr(base, name)
    raise AttributeError(f"module 'koopcli.systems' has no attribute {name!r}")


__all__ = ["MODULES", "RECORDED", "SYSTEMS", "SimulationConfig", "SimulationResult", "System",
           "get_system"]
