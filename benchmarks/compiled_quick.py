"""The compiled whole update on the ``quick`` profile's networks (2x64, batch 256, 3 seeds, the cost side on):
eager, compiled with the agent's own sequence of network calls (``unfused``) and compiled with the fused graph
(the default of ``algorithms.deep.compiled_update``), timed in turn each round so that a busy machine slows all
alike (``bench.execution.machine_speed.quick_rates``).

    python benchmarks/compiled_quick.py                          # 30 rounds of 0.7 s each, inductor, 1 thread
    python benchmarks/compiled_quick.py --rounds 10 --json

Prints each one's median milliseconds an update and the medians (and ranges) of the rounds' ratios. Compiling
takes a minute or two the first time (inductor's on-disk cache keeps it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=30, help="rounds of the three, in turn (default 30)")
    p.add_argument("--seconds", type=float, default=0.7, help="time of each measurement (default 0.7 s)")
    p.add_argument("--backend", default="inductor", help="torch.compile backend (default inductor)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.seconds <= 0 or args.threads < 1:
        print("compiled_quick: --rounds and --threads must be at least 1 and --seconds above 0", file=sys.stderr)
        return 2
    import torch

    from bench.execution.machine_speed import quick_rates, synthetic

    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    got = quick_rates(device, synthetic(device), args.seconds, args.backend, repeats=args.rounds)
    ms = {name: 1000.0 / statistics.median(got[f"quick_{name}_updates_per_s"])
          for name in ("eager", "unfused", "compiled")}
    got["median_ms_per_update"] = ms
    if args.json:
        print(json.dumps(got, indent=2))
        return 0
    print(f"quick profile's update, {args.rounds} rounds of {args.seconds} s, {args.threads} thread(s):")
    print(f"  eager    {ms['eager']:6.1f} ms")
    for label, name, key in (("unfused", "unfused", "quick_unfused_over_eager"),
                             ("fused", "compiled", "quick_compiled_over_eager")):
        low, high = got[f"{key}_range"]
        print(f"  {label:<8} {ms[name]:6.1f} ms   {got[key]:.2f}x eager (rounds {low:.2f}-{high:.2f})")
    low, high = got["quick_fused_over_unfused_range"]
    print(f"  fused over unfused {got['quick_fused_over_unfused']:.2f}x (rounds {low:.2f}-{high:.2f})")
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
