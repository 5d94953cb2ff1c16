"""Device and thread choice, made at run time."""

from __future__ import annotations

import os
import sys


def limit_threads(n: int = 1) -> None:
    """One BLAS / torch thread per worker (two threads in each of two workers on a 2-core machine
    runs about ten times slower)."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(n)
    except ImportError:  # pragma: no cover
        pass
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(n)
    else:   # torch is not loaded (a gridworld worker need not pay its ~3 s import): it takes the count when it is
        for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[name] = str(n)


def pick_device(name: str = "auto"):
    """``auto``: CUDA when present, else CPU (a ``torch.device``)."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
