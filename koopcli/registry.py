"""Name -> class registries that import a class only when it is looked up.

A stage that trains ``freeze`` on the block should not pay for the peg's numba kernels or
torch: each registry line names where its class lives (``"module:attribute"``), and
``registry[name]`` imports that module on first use. Names, ``in`` and ``len`` import
nothing; ``values()``/``items()`` import every entry (``koop list``, the contract tests).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import Any, Generic, TypeVar

T = TypeVar("T")


def resolve(ref: str) -> Any:
    """The object ``"package.module:attribute"`` names, importing its module."""
    module, _, attribute = ref.partition(":")
    return getattr(importlib.import_module(module), attribute)


class Registry(Mapping[str, T], Generic[T]):
    """A read-only mapping of names to ``"module:attribute"`` references, resolved lazily."""

    def __init__(self, refs: Mapping[str, str]) -> None:
        self._refs = dict(refs)
        self._loaded: dict[str, T] = {}

    def __getitem__(self, name: str) -> T:
        try:
            return self._loaded[name]
        except KeyError:
            pass
        ref = self._refs[name]  # KeyError for an unknown name, as a dict
        value: T = resolve(ref)
        self._loaded[name] = value
        return value

    def __iter__(self) -> Iterator[str]:
        return iter(self._refs)

    def __len__(self) -> int:
        return len(self._refs)

    def __contains__(self, name: object) -> bool:
        return name in self._refs

    def ref(self, name: str) -> str:
        """Where ``name``'s object lives, without importing it."""
        return self._refs[name]

    def __or__(self, other: Registry[T]) -> Registry[T]:
        return Registry({**self._refs, **other._refs})

    def __repr__(self) -> str:
        return f"Registry({self._refs!r})"
