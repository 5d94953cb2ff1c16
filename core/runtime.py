"""Device and thread choice, made at run time."""

from __future__ import annotations

import os
import sys


def limit_threads(n: int = 1) -> None:
    """``n`` BLAS / torch threads in this process (two threads in each of two workers on a 2-core machine run about
    ten times slower): the BLAS libraries loaded now, torch if it is loaded, and ``OMP_NUM_THREADS`` /
    ``MKL_NUM_THREADS`` for a torch imported later and for the child processes."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(n)
    except ImportError:  # pragma: no cover
        pass
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):   # a torch imported later takes it (and so do children)
        os.environ[name] = str(n)
    torch = sys.modules.get("torch")    # not imported here: a gridworld worker need not pay its ~3 s import
    if torch is not None:
        torch.set_num_threads(n)


def pick_device(name: str = "auto"):
    """``auto``: CUDA when present, else CPU (a ``torch.device``)."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
