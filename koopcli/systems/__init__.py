"""Dynamical systems, one module each, looked up by name in ``SYSTEMS``."""

from __future__ import annotations

from koopcli.systems.base import SimulationConfig, SimulationResult, System
from koopcli.systems.block import SlidingBlock
from koopcli.systems.peg import Peg

SYSTEMS: dict[str, type[System]] = {
    SlidingBlock.name: SlidingBlock,
    Peg.name: Peg,
}


def get_system(name: str) -> type[System]:
    """The system class registered as ``name``; the error lists the valid names."""
    try:
        return SYSTEMS[name]
    except KeyError:
        raise KeyError(f"unknown system {name!r}; choose one of {sorted(SYSTEMS)}") from None


__all__ = ["SYSTEMS", "SimulationConfig", "SimulationResult", "System", "get_system"]
