"""Experiments, sweeps, tables and figures of idve-bench (the only package that knows sweeps)."""
