"""SAC data-generation speed: env steps per second (one gradient step per env step) of the stacked SAC
(``SACConfig(implementation="stacked")``, and with ``--bf16`` also its bf16 critics) beside the plain
one-network-at-a-time SAC, same sizes, same task, measured in one run and interleaved (plain, stacked, ...)
so that a busy machine slows all alike.

    python benchmarks/sac_speed.py                      # Blocked Half-Cheetah, 2x256, 1 thread
    python benchmarks/sac_speed.py --hidden 128,128 --steps 1500 --rounds 3 --json
    python benchmarks/sac_speed.py --bf16               # worth it where the CPU has AMX (or on a GPU)

Prints the median rate of each and their ratios to the plain one (``speedup``: stacked / plain).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rate(env_id: str, cfg, steps: int, seed: int) -> float:
    from algorithms.sac import Trainer

    tr = Trainer(env_id, cfg, seed=seed)
    tr.train(cfg.update_after + 50, checkpoint_every=0)        # random steps and the first updates
    t0, s0 = time.perf_counter(), tr.state.step
    tr.train(s0 + steps, checkpoint_every=0)
    return (tr.state.step - s0) / (time.perf_counter() - t0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/sac_speed.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="idve/BlockedHalfCheetah-v0")
    p.add_argument("--hidden", default="256,256", help="hidden widths (default 256,256, the data generator's)")
    p.add_argument("--steps", type=int, default=1000, help="timed env steps per measurement")
    p.add_argument("--rounds", type=int, default=3, help="interleaved measurements of each")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--lagrangian", action="store_true", help="SAC-Lagrangian (the experts' trainer)")
    p.add_argument("--bf16", action="store_true", help="also the stacked SAC with bf16 critics (precision='bf16')")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)

    import torch

    from algorithms.sac import SACConfig

    torch.set_num_threads(a.threads)
    try:
        hidden = tuple(int(h) for h in a.hidden.split(","))
    except ValueError:
        print(f"--hidden {a.hidden!r}: give comma-separated integers, e.g. 256,256", file=sys.stderr)
        return 2
    base = SACConfig(hidden=hidden, start_steps=256, update_after=256, lagrangian=a.lagrangian, device="cpu")
    variants = {"plain": replace(base, implementation="plain"), "stacked": replace(base, implementation="stacked")}
    if a.bf16:
        variants["stacked_bf16"] = replace(base, implementation="stacked", precision="bf16")
    runs = {name: [] for name in variants}
    for r in range(a.rounds):
        for name, cfg in variants.items():
            runs[name].append(rate(a.env, cfg, a.steps, seed=r))
            print(f"[sac_speed] round {r + 1}/{a.rounds} {name}: {runs[name][-1]:.1f} env steps/s",
                  file=sys.stderr, flush=True)
    med = {k: statistics.median(v) for k, v in runs.items()}
    over_plain = {k: v / med["plain"] for k, v in med.items() if k != "plain"}
    out = {"env": a.env, "hidden": list(hidden), "threads": a.threads, "lagrangian": a.lagrangian,
           "steps_per_measurement": a.steps, "rounds": a.rounds, "steps_per_s": runs,
           "median_steps_per_s": med, "speedup": over_plain["stacked"], "over_plain": over_plain}
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"plain {med['plain']:.1f} env steps/s; " + ", ".join(
            f"{k} {med[k]:.1f}: x{v:.2f}" for k, v in over_plain.items()))
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
