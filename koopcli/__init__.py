"""koop: Koopman models of rigid bodies making and breaking contact.

The public API (``koopcli.api``): :func:`load_model`, a trained model in your own code, and
:func:`load_trajectories`, a study entry's trajectories on a model's step. Both are imported
on first use, so ``koop --help`` stays fast.
"""

from typing import Any

__version__ = "0.1.0"

__all__ = ["Model", "Trajectories", "load_model", "load_trajectories"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from koopcli import api

        return getattr(api, name)
    raise AttributeError(f"module 'koopcli' has no attribute {name!r}")
