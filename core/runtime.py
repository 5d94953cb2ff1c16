"""Device and thread choice, made at run time."""

from __future__ import annotations


def limit_threads(n: int = 1) -> None:
    """One BLAS / torch thread per worker (two threads in each of two workers on a 2-core machine
    runs about ten times slower)."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(n)
    except ImportError:  # pragma: no cover
        pass
    try:
        import torch

        torch.set_num_threads(n)
    except ImportError:  # pragma: no cover
        pass


def pick_device(name: str = "auto"):
    """``auto``: CUDA when present, else CPU (a ``torch.device``)."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
