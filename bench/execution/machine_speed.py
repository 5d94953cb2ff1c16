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


def make_agent(k, precision, fused, device, compiled: str = "", hidden=HIDDEN, fused_graph: bool = True):
    """``compiled``: a torch.compile backend for the compiled whole update (``algorithms.deep.compiled_update``),
    "" for the eager update; ``fused_graph``: its graph with fewer, larger products (False: the agent's own
    sequence of network calls)."""
    from algorithms.deep.idve import IDVE, IDVEConfig

    cfg = IDVEConfig(warmup_steps=0, precision=precision, fused_adam=fused, refresh_every=10**9, hidden=hidden)
    agent = IDVE(cfg, OBS_DIM, ACT_DIM, list(range(1, k + 1)), device)
    if compiled:
        from algorithms.deep.compiled_update import compile_update

        compile_update(agent, compiled, fused_graph)
    return agent


def quick_rates(device, data, seconds: float, backend: str, repeats: int = 5) -> dict:
    """The ``quick`` profile's update (2x64 networks, batch 256, its 3 seeds): eager, the compiled update with the
    agent's own network calls (``unfused``) and the fused one (the default), measured in turn ``repeats`` times:
    updates/s of each and the median and range of the per-round ratios (the spread is the machine's noise)."""
    agents = [make_agent(3, "fp32", False, device, hidden=(64, 64)),
              make_agent(3, "fp32", False, device, backend, hidden=(64, 64), fused_graph=False),
              make_agent(3, "fp32", False, device, backend, hidden=(64, 64))]
    for agent in agents:
        updates_per_s(agent, data, 0.2)          # compiled before the clock starts
    rates = []
    for r in range(repeats):          # the order rotates each round, so that drift within a round biases none
        order = [(r + i) % len(agents) for i in range(len(agents))]
        measured = {i: updates_per_s(agents[i], data, seconds) for i in order}
        rates.append([measured[i] for i in range(len(agents))])

    def ratio(i, j):
        values = [r[i] / r[j] for r in rates]
        return float(np.median(values)), [min(values), max(values)]

    (fused, fused_range), (unfused, unfused_range), (gain, gain_range) = ratio(2, 0), ratio(1, 0), ratio(2, 1)
    return {"quick_eager_updates_per_s": [r[0] for r in rates],
            "quick_unfused_updates_per_s": [r[1] for r in rates],
            "quick_compiled_updates_per_s": [r[2] for r in rates],
            "quick_compiled_over_eager": fused, "quick_compiled_over_eager_range": fused_range,
            "quick_unfused_over_eager": unfused, "quick_unfused_over_eager_range": unfused_range,
            "quick_fused_over_unfused": gain, "quick_fused_over_unfused_range": gain_range}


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
