"""koop: Koopman models of rigid bodies making and breaking contact.

The public API is :func:`load_model` (``koopcli.api``): a trained model in your own code.
It is imported on first use, so ``koop --help`` stays fast.
"""

from typing import Any

__version__ = "0.1.0"

__all__ = ["load_model"]


def __getattr__(name: str) -> Any:
    if name == "load_model":
        from koopcli.api import load_model

        return load_model
    raise AttributeError(f"module 'koopcli' has no attribute {name!r}")
