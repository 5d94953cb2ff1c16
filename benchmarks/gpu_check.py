"""The GPU check (``benchmarks/gpu_check.sh``): how fast the continuous methods train on this device, and what the
paper profile's whole Table 2 would take here.

1. ``python -m bench.speed --device DEVICE --json`` (the stacked-update grid and the matmul peak), in a subprocess,
   its JSON kept whole;
2. ``--updates`` standard-profile updates (2x256 networks, batch 256, the cost side active) of ``fdvl`` and
   ``idve_code`` with all 5 seeds stacked in one process, on synthetic data of Half-Cheetah's shapes
   (``bench.speed.synthetic``: the rate does not depend on the values), after ``--warm`` untimed updates;
3. the projection: the paper profile runs 1M updates of 5 stacked seeds per (task, method), 4 tasks x 8 methods;
   each IDVE variant at ``idve_code``'s measured rate, f-DVL, its control and IQ-Learn at ``fdvl``'s, one run at a
   time, evaluations left out (they are environment steps, on the CPU).

Writes ``RESULTS/speed/gpu_check-<device>-<machine id>.json`` and prints updates/s and the projected hours.

    python benchmarks/gpu_check.py --device cuda            # what gpu_check.sh runs
    python benchmarks/gpu_check.py --device cpu --updates 5 --warm 1 --speed-seconds 0.1 --speed-ks 1 --results /tmp/r
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

MEASURED = ("fdvl", "idve_code")
# the Table 2 methods and whose measured rate stands for each (the same networks and losses up to the cost side)
RATE_OF = {"idve": "idve_code", "idve_code": "idve_code", "idve_floor": "idve_code", "idve_wo_s": "idve_code",
           "idve_wo_a": "idve_code", "fdvl": "fdvl", "fdvl_chi2": "fdvl", "iqlearn": "fdvl"}


def positive(kind):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
        return value
    return parse


def standard_agent(method: str, device):
    """``method``'s agent with the standard profile's config (Blocked Half-Cheetah's) and its 5 seeds, the warm-up
    over (the cost side trains from the first timed update)."""
    from bench.execution.machine_speed import ACT_DIM, OBS_DIM
    from bench.runs.continuous import ContinuousRun

    run = ContinuousRun(method, "blocked-halfcheetah", "standard")
    cfg = run.config()
    cfg = type(cfg)(**{**cfg.__dict__, **({"warmup_steps": 0} if "warmup_steps" in cfg.__dict__ else {})})
    from algorithms.deep.registry import get_method

    return get_method(method).agent_class()(cfg, OBS_DIM, ACT_DIM, run.seeds(), device)


def method_rate(method: str, device, data, updates: int, warm: int) -> dict:
    """Updates/s of one process updating all 5 seeds (one update = every seed's)."""
    import torch

    agent = standard_agent(method, device)
    for _ in range(warm):
        agent.update(data)
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(updates):
        agent.update(data)
    if device.type == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - t0
    return {"updates": updates, "seconds": seconds, "updates_per_s": updates / seconds, "seeds": len(agent.seeds)
            if hasattr(agent, "seeds") else 5}


def projection(rates: dict) -> dict:
    """Hours of the paper profile's Table 2 at the measured rates (training only, one run at a time)."""
    from bench.runs.continuous import MUJOCO_TASKS as TASKS
    from bench.runs.continuous import get_profile

    steps = get_profile("paper").steps
    per_method = {m: len(TASKS) * steps / rates[src]["updates_per_s"] / 3600 for m, src in RATE_OF.items()}
    return {"paper_steps": steps, "tasks": len(TASKS), "hours_per_method": per_method,
            "table2_hours": sum(per_method.values()), "rate_of": RATE_OF}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/gpu_check.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda", help="cuda (default) or cpu")
    p.add_argument("--updates", type=positive(int), default=3000, help="timed updates per method (default 3000)")
    p.add_argument("--warm", type=positive(int), default=50, help="untimed updates first (default 50)")
    p.add_argument("--speed-seconds", type=positive(float), default=2.0,
                   help="bench.speed's time per measurement (default 2)")
    p.add_argument("--speed-ks", default="5,10,20", help="bench.speed's stack sizes (default 5,10,20)")
    p.add_argument("--speed-hidden", default="256,256", help="bench.speed's network widths (default 256,256)")
    p.add_argument("--results", default="results", help="the JSON goes to RESULTS/speed/ (default results)")
    args = p.parse_args(argv)
    import torch

    if args.device not in ("cuda", "cpu"):
        print(f"error: --device {args.device!r}: use cuda or cpu", file=sys.stderr)
        return 2
    if args.device == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda: no CUDA device here (torch.cuda.is_available() is False); "
              "use --device cpu", file=sys.stderr)
        return 2
    from bench.execution.machine_speed import machine_id, synthetic
    from core.io import atomic_write_text

    device = torch.device(args.device)
    out_dir = Path(args.results) / "speed"
    t_start = time.perf_counter()
    speed = subprocess.run([sys.executable, "-m", "bench.speed", "--device", args.device, "--json", "--seconds",
                            str(args.speed_seconds), "--ks", args.speed_ks, "--hidden", args.speed_hidden,
                            "--results", str(args.results)],
                           cwd=ROOT, capture_output=True, text=True)
    if speed.returncode != 0:
        print(f"error: bench.speed failed (exit {speed.returncode}): {speed.stderr.strip().splitlines()[-1:]}",
              file=sys.stderr)
        return 1
    torch.manual_seed(0)
    data = synthetic(device)
    rates = {}
    for method in MEASURED:
        rates[method] = method_rate(method, device, data, args.updates, args.warm)
        print(f"{method}: {rates[method]['updates_per_s']:.1f} updates/s (5 seeds stacked, standard profile, "
              f"{args.device})", flush=True)
    proj = projection(rates)
    machine = machine_id(device)
    result = {"device": args.device, "machine": machine, "bench_speed": json.loads(speed.stdout), "rates": rates,
              "projection": proj, "wall_s": time.perf_counter() - t_start,
              "settings": {"updates": args.updates, "warm": args.warm, "speed_seconds": args.speed_seconds,
                           "speed_ks": args.speed_ks, "speed_hidden": args.speed_hidden}}
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"gpu_check-{args.device}-{machine['id']}.json"
    atomic_write_text(path, json.dumps(result, indent=1) + "\n")
    best = result["bench_speed"]
    print(f"bench.speed: best {best['best_config']} {best['best_aggregate_updates_per_s']:.1f} aggregate updates/s "
          f"({best['best_over_plain']:.2f}x plain, peak fraction {best['peak_fraction']:.2f})")
    print(f"paper profile, whole Table 2 ({proj['tasks']} tasks x {len(RATE_OF)} methods x {proj['paper_steps']:,} "
          f"updates of 5 seeds): {proj['table2_hours']:.1f} h of training here, one run at a time")
    print(f"-> {path} ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
