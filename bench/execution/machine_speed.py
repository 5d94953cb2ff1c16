"""How fast continuous IDVE updates on this machine: synthetic data of HalfCheetah's shapes, the agents of each
configuration, their updates/s and FLOPs, the matrix-multiply peak, and the per-machine cache that ``choose`` reads
(or measures briefly) for ``bench.run --speed auto``. ``python -m bench.speed`` is the benchmark's command line."""

from __future__ import annotations

import hashlib
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from core.io import read_json

OBS_DIM, ACT_DIM = 17, 6
HIDDEN = (256, 256)      # the networks measured (the paper's and the standard profile's)


def machine_id(device) -> dict:
    """What the measured rates depend on: CPU model and capability (or the GPU), torch version."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    out = {"cpu": cpu, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__,
           "device": str(device)}
    if device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(device)
    out["id"] = hashlib.sha256(json.dumps(out, sort_keys=True).encode()).hexdigest()[:12]
    return out


def cache_path(results: str | Path, device) -> Path:
    return Path(results) / "speed" / f"{machine_id(device)['id']}.json"


def write_cache(path: Path, result: dict) -> None:
    from core.io import atomic_write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(result, indent=1) + "\n")


def choose(device, results: str | Path = "results", seconds: float = 1.0, log=lambda *a: None) -> dict:
    """The execution settings (``EXECUTION_FIELDS``) of the fastest fp32 configuration on this machine: from the
    cache written by ``python -m bench.speed``, else measured now (K = 5, fused Adam on and off) and cached."""
    path = cache_path(results, device)
    try:
        cached = read_json(path, "speed cache", 2**20)
        # the runs use one thread each, and the benchmark's networks (a cache of other widths is a test's)
        if cached.get("threads", 1) == 1 and tuple(cached.get("hidden", HIDDEN)) == HIDDEN:
            best = max((c for c in cached["all_configs"] if c["precision"] == "fp32" and not c.get("compiled")),
                       key=lambda c: c["aggregate_updates_per_s"])
            return {"fused_adam": bool(best["fused_adam"])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass                                     # no cache, or not one we can read: measure again
    torch.manual_seed(0)
    data = synthetic(device)
    rates = {}
    for fused in (False, True):
        try:
            rates[fused] = updates_per_s(make_agent(5, "fp32", fused, device), data, seconds)
        except (RuntimeError, ValueError):
            continue
    fused = max(rates, key=rates.get) if rates else False
    configs = [{"k": 5, "precision": "fp32", "fused_adam": f, "aggregate_updates_per_s": 5 * r}
               for f, r in rates.items()]
    write_cache(path, {"machine": machine_id(device), "all_configs": configs, "threads": 1,
                       "measured_by": "bench.speed.choose"})
    measured = ", ".join(f"fused={f}: {5 * r:.1f}" for f, r in rates.items())
    log(f"speed: fused Adam {'on' if fused else 'off'} here ({measured} aggregate updates/s; cached in {path})")
    return {"fused_adam": fused}


def synthetic(device, n=20_000, seed=0):
    from algorithms.deep.common import OfflineData

    rng = np.random.default_rng(seed)

    def part():
        return {"observations": rng.normal(size=(n, OBS_DIM)), "actions": np.tanh(rng.normal(size=(n, ACT_DIM))),
                "rewards": rng.normal(size=n), "costs": np.zeros(n), "next_observations": rng.normal(size=(n, OBS_DIM)),
                "terminals": np.zeros(n)}

    return OfflineData(part(), part(), device)


def make_agent(k, precision, fused, device, compiled: str = "", hidden=HIDDEN):
    """``compiled``: a torch.compile backend for the compiled whole update (``algorithms.deep.compiled_update``),
    "" for the eager update."""
    from algorithms.deep.idve import IDVE, IDVEConfig

    cfg = IDVEConfig(warmup_steps=0, precision=precision, fused_adam=fused, refresh_every=10**9, hidden=hidden)
    agent = IDVE(cfg, OBS_DIM, ACT_DIM, list(range(1, k + 1)), device)
    if compiled:
        from algorithms.deep.compiled_update import compile_update

        compile_update(agent, compiled)
    return agent


def quick_rates(device, data, seconds: float, backend: str, repeats: int = 3) -> dict:
    """The ``quick`` profile's update (2x64 networks, batch 256, its 3 seeds), eager and compiled, measured in
    turn ``repeats`` times: updates/s of each and their ratios (the spread is the machine's noise)."""
    eager = make_agent(3, "fp32", False, device, hidden=(64, 64))
    compiled = make_agent(3, "fp32", False, device, backend, hidden=(64, 64))
    rates = [(updates_per_s(eager, data, seconds), updates_per_s(compiled, data, seconds)) for _ in range(repeats)]
    ratios = [c / e for e, c in rates]
    return {"quick_eager_updates_per_s": [e for e, _ in rates], "quick_compiled_updates_per_s": [c for _, c in rates],
            "quick_compiled_over_eager": float(np.median(ratios)),
            "quick_compiled_over_eager_range": [min(ratios), max(ratios)]}


def updates_per_s(agent, data, seconds: float) -> float:
    for _ in range(5):
        agent.update(data)
    if agent.device.type == "cuda":
        torch.cuda.synchronize()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        agent.update(data)
        n += 1
    if agent.device.type == "cuda":
        torch.cuda.synchronize()
    return n / (time.perf_counter() - t0)


def flops_per_update(agent, data) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        agent.update(data)
    return float(counter.get_total_flops())


def matmul_rate(k, dtype, device, seconds: float, batch=256, width=256) -> float:
    """FLOP/s of [K, batch, width] @ [K, width, width], the networks' hidden-layer product."""
    a = torch.randn(k, batch, width, device=device, dtype=dtype)
    b = torch.randn(k, width, width, device=device, dtype=dtype)
    for _ in range(3):
        torch.bmm(a, b)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        torch.bmm(a, b)
        n += 1
    if device.type == "cuda":
        torch.cuda.synchronize()
    return 2.0 * k * batch * width * width * n / (time.perf_counter() - t0)
