"""Explicit random streams: every stage derives its own from the root seed and its name."""

from __future__ import annotations

import zlib

import numpy as np


def _key(text: str) -> int:
    return zlib.crc32(text.encode())


def rng_for(seed: int, *names: str) -> np.random.Generator:
    """A generator for ``(seed, *names)``, independent of call order elsewhere."""
    return np.random.default_rng([seed, *(_key(n) for n in names)])


def int_seed_for(seed: int, *names: str) -> int:
    """A 31-bit integer seed for libraries that take one (scikit-learn, torch)."""
    return int(rng_for(seed, *names).integers(0, 2**31 - 1))
