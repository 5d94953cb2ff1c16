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
the ``quick`` profile's update (2x64, 3 seeds) eager, compiled with the agent's own network calls and compiled with the
fused graph (the default: fewer, larger products), in turn, five times (``quick_*`` keys).
``--hidden`` measures other networks than the benchmark's 2x256 (the tests: 2x16); ``choose`` trusts only a cache of
2x256 and eager configurations.

The result is cached per machine (``results/speed/<machine>.json``, ``machine_id``); ``choose`` reads it (or
measures, briefly) for ``bench.run --speed auto``: the execution settings that do not change what a run learns
(``bench.runs.continuous.EXECUTION_FIELDS``: fused Adam). bf16 changes what is computed, so it is never chosen by itself
(``--set precision='"bf16"'`` asks for it; it enters the run key).
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from bench.execution.machine_speed import (
    HIDDEN,
    cache_path,
    flops_per_update,
    machine_id,
    make_agent,
    matmul_rate,
    quick_rates,
    synthetic,
    updates_per_s,
    write_cache,
)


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
        u_low, u_high = quick["quick_unfused_over_eager_range"]
        log(f"quick profile (2x64, 3 seeds): compiled {quick['quick_compiled_over_eager']:.2f}x eager "
            f"(range {low:.2f}-{high:.2f}); its graph with the agent's own network calls "
            f"{quick['quick_unfused_over_eager']:.2f}x (range {u_low:.2f}-{u_high:.2f}); fused over unfused "
            f"{quick['quick_fused_over_unfused']:.2f}x")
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
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
