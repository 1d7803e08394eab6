"""The torch settings of a fit: threads on the CPU, deterministic kernels on an accelerator.

Shared by the deep fits (:mod:`koopcli.models.deep.fit`) and the multi-step modal fits
(:mod:`koopcli.models.modal_fit`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def torch_settings(device: str) -> Iterator[None]:
    """Use every CPU core for a CPU fit, deterministic kernels on an accelerator; restore.

    On the CPU the fit's kernels (dense products, element-wise maps, reductions) are
    deterministic for a fixed thread count already, and ``use_deterministic_algorithms``
    would import torch's compiler stack (about 2 s a stage on 2 cores) for nothing.
    """
    threads = torch.get_num_threads()
    on_cpu = device == "cpu"
    det = torch.are_deterministic_algorithms_enabled()
    det_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        if on_cpu:
            torch.set_num_threads(max(1, len(os.sched_getaffinity(0))))
        else:
            torch.use_deterministic_algorithms(True, warn_only=True)
        yield
    finally:
        torch.set_num_threads(threads)
        if not on_cpu:
            torch.use_deterministic_algorithms(det, warn_only=det_warn)
