"""``python -m bench.speed``: how fast continuous IDVE updates on this machine (a benchmark).

Measured in one run, on synthetic data with HalfCheetah's shapes (17-dim observations, 6-dim
actions), the cost side active (after warm-up):

* ``plain``: one seed, eager fp32 torch;
* ``stacked``: K = 5 seeds stacked in one process (aggregate updates/s = K x updates/s);
* every configuration of a small grid (K, bf16 autocast, fused Adam), the fastest reported as
  ``best``;
* the machine's fp32 and bf16 batched matrix-multiply rates for the shapes the networks use,
  so that ``peak_fraction`` = the best configuration's achieved FLOP/s over the measured peak of
  the precision it computes in. FLOPs per update are counted by torch's FlopCounterMode.

Threads: one torch thread by default (``--threads``), as one joblib worker would use.

``fp32_ceiling_over_plain`` is the most any fp32 configuration could reach: the measured fp32 peak over the FLOP/s
plain achieves. Tried and left out of the grid: ``torch.compile`` of each network's forward (inductor, CPU, torch
2.13) ran slower than eager (35 vs 47 aggregate updates/s at K=5 on an AMD EPYC core). ``--compiled`` adds the
compiled whole update (``algorithms.deep.compiled_update``: losses, gradients and Adam in one graph) at each K, and
the ``quick`` profile's update (2x64, 3 seeds) eager against compiled, in turn, three times (``quick_*`` keys).
``--hidden`` measures other networks than the benchmark's 2x256 (the tests: 2x16); ``choose`` trusts only a cache of
2x256 and eager configurations.

The result is cached per machine (``results/speed/<machine>.json``, ``machine_id``); ``choose`` reads it (or
measures, briefly) for ``bench.run --speed auto``: the execution settings that do not change what a run learns
(``bench.runs.continuous.EXECUTION_FIELDS``: fused Adam). bf16 changes what is computed, so it is never chosen by itself
(``--set precision='"bf16"'`` asks for it; it enters the run key).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import sys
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.speed", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--seconds", type=float, default=3.0, help="time per measurement (default 3 s)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--ks", default="5,10,20", help="stack sizes tried for the best configuration")
    p.add_argument("--hidden", default=",".join(map(str, HIDDEN)),
                   help="hidden layer widths of the networks measured (default 256,256; smaller: the tests)")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda")
    p.add_argument("--results", default="results", help="the result is cached in RESULTS/speed/ (default results)")
    p.add_argument("--no-cache", action="store_true", help="do not write the per-machine cache")
    p.add_argument("--compiled", action="store_true",
                   help="also the compiled whole update (fp32, each K) and the quick profile's update eager against "
                        "compiled (compiling takes minutes on a CPU)")
    p.add_argument("--compile-backend", default="inductor", help="torch.compile backend of --compiled "
                   "(default inductor; eager: the graph traced, no code generated)")
    args = p.parse_args(argv)
    from core.runtime import pick_device

    try:
        hidden = tuple(int(w) for w in args.hidden.split(","))
        if not hidden or min(hidden) < 1:
            raise ValueError
    except ValueError:
        print(f"error: --hidden {args.hidden!r}: use positive widths separated by commas, e.g. 256,256",
              file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    device = pick_device(args.device)
    data = synthetic(device)
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))

    plain_agent = make_agent(1, "fp32", False, device, hidden=hidden)
    plain = updates_per_s(plain_agent, data, args.seconds)
    plain_flops = flops_per_update(plain_agent, data)
    log(f"plain (1 seed, fp32, eager): {plain:.1f} updates/s")
    stacked_agent = make_agent(5, "fp32", False, device, hidden=hidden)
    stacked = 5 * updates_per_s(stacked_agent, data, args.seconds)
    log(f"stacked K=5: {stacked:.1f} aggregate updates/s ({stacked / plain:.2f}x plain)")

    configs = []
    for k in [int(x) for x in args.ks.split(",")]:
        for precision in ("fp32", "bf16"):
            for fused in (False, True):
                try:
                    agent = make_agent(k, precision, fused, device, hidden=hidden)
                    rate = k * updates_per_s(agent, data, args.seconds)
                    flops = flops_per_update(agent, data) / k
                except (RuntimeError, ValueError) as exc:  # e.g. fused Adam unsupported here
                    log(f"  K={k} {precision} fused={fused}: skipped ({str(exc).splitlines()[0]})")
                    continue
                configs.append({"k": k, "precision": precision, "fused_adam": fused, "aggregate_updates_per_s": rate,
                                "flops_per_seed_update": flops})
                log(f"  K={k:<3} {precision} fused={fused!s:<5}: {rate:8.1f} aggregate updates/s")
        if args.compiled:
            agent = make_agent(k, "fp32", False, device, args.compile_backend, hidden)
            rate = k * updates_per_s(agent, data, args.seconds)
            # the FLOPs of the same update, counted on the eager one past its first (which refreshes the buffer)
            eager = make_agent(k, "fp32", False, device, hidden=hidden)
            eager.update(data)
            flops = flops_per_update(eager, data) / k
            configs.append({"k": k, "precision": "fp32", "fused_adam": False, "compiled": True,
                            "aggregate_updates_per_s": rate, "flops_per_seed_update": flops})
            log(f"  K={k:<3} fp32 compiled    : {rate:8.1f} aggregate updates/s")
    best = max(configs, key=lambda c: c["aggregate_updates_per_s"])
    quick = quick_rates(device, data, args.seconds, args.compile_backend) if args.compiled else {}
    if quick:
        low, high = quick["quick_compiled_over_eager_range"]
        log(f"quick profile (2x64, 3 seeds): compiled {quick['quick_compiled_over_eager']:.2f}x eager "
            f"(range {low:.2f}-{high:.2f})")
    peak = {dt: matmul_rate(best["k"], dt, device, args.seconds, width=hidden[0])
            for dt in (torch.float32, torch.bfloat16)}
    peak_named = {"fp32": peak[torch.float32], "bf16": peak[torch.bfloat16]}
    achieved = best["aggregate_updates_per_s"] * best["flops_per_seed_update"]
    out = {
        "plain_updates_per_s": plain,
        "stacked_aggregate_updates_per_s": stacked,
        "stacked_over_plain": stacked / plain,
        "best_config": {"k": best["k"], "precision": best["precision"], "fused_adam": best["fused_adam"],
                        "compiled": bool(best.get("compiled"))},
        "best_aggregate_updates_per_s": best["aggregate_updates_per_s"],
        "best_over_plain": best["aggregate_updates_per_s"] / plain,
        "peak_fraction": achieved / peak_named[best["precision"]],
        "plain_peak_fraction": plain * plain_flops / peak_named["fp32"],
        "fp32_ceiling_over_plain": peak_named["fp32"] / (plain * plain_flops),
        "achieved_gflops": achieved / 1e9,
        "peak_gflops": {k: v / 1e9 for k, v in peak_named.items()},
        "flops_per_seed_update": best["flops_per_seed_update"],
        "device": str(device), "threads": args.threads, "hidden": list(hidden), "all_configs": configs,
        "machine": machine_id(device),
        **quick,
    }
    if not args.no_cache:
        write_cache(cache_path(args.results, device), out)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        log(f"best: {out['best_config']} {out['best_aggregate_updates_per_s']:.1f} aggregate updates/s "
            f"= {out['best_over_plain']:.2f}x plain; {out['achieved_gflops']:.1f} GFLOP/s of a measured "
            f"{out['peak_gflops'][best['precision']]:.1f} GFLOP/s {best['precision']} peak "
            f"(peak_fraction {out['peak_fraction']:.2f}); plain runs at {out['plain_peak_fraction']:.2f} of the fp32 "
            f"peak, so no fp32 configuration can beat it by more than {out['fp32_ceiling_over_plain']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
