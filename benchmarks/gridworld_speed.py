"""Speed of the gridworld half, measured in one run on this machine (a benchmark, not a test).

1. The exact Newton solver of Eq 13 against the authors' schedule for the same objective
   (full-batch Adam, lr 1e-2, 50,000 steps), on one setting-1 dataset: time ratio and the
   objective each reaches.
2. Tabular IDVE's Adam phases (``algorithms/tabular/idve.py``), the compiled loops (``engine="jit"``,
   ``adam_jit.py``) against the NumPy reference (``engine="numpy"``), interleaved: microseconds per step of
   the V^r phase (Eq 13) and the V^c phase (Eq 12), and the ratios.
3. The stacked solve (``idve.train_stacked``, ``adam_jit.adam_*_stacked``) against each problem alone on the
   one-problem compiled loops: microseconds per problem and Adam step of the V^r phase at B problems of setting 1
   (15 and 45: a table1 stack per layout), interleaved, and whether the values are bit for bit the same.
4. ``bench.run table1`` end to end into a fresh results folder (2 workers, the numba cache empty), here and at
   ``--before REV`` (default: the last commit before the stacked solve), one after the other in one run, and the ratio
   (``--no-table1`` skips it). On a machine shared with other work compare the ratios, not the seconds.

    .venv/bin/python benchmarks/gridworld_speed.py [--json] [--no-table1] [--before REV]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from algorithms.common import chi2_f_star, chi2_w_star  # noqa: E402
from algorithms.tabular.common import solve_reward_value, terminal_values, transition_table  # noqa: E402
from core.runtime import limit_threads  # noqa: E402
from envs.gridworld import get_layout  # noqa: E402
from offline_data.gridworld import make_dataset  # noqa: E402


def adam_reward_value(table, lam, steps=50_000, lr=1e-2, gamma=0.99):
    """The authors' schedule on Eq 13 (same objective as the Newton solver, ridge omitted)."""
    mdp = table.mdp
    v = terminal_values(mdp, gamma)
    free = ~mdp.terminal
    mu0 = (1 - lam) * table.state_distribution() * free
    w = lam * table.weight
    s, sn, r = table.states, table.next_states, table.rewards
    m = np.zeros(mdp.n_states)
    u = np.zeros(mdp.n_states)
    b1, b2, eps = 0.9, 0.999, 1e-8
    for t in range(1, steps + 1):
        delta = r + gamma * v[sn] - v[s]
        g_t = w * chi2_w_star(delta)
        grad = mu0 - np.bincount(s, g_t, mdp.n_states) + gamma * np.bincount(sn, g_t, mdp.n_states)
        grad[~free] = 0
        m = b1 * m + (1 - b1) * grad
        u = b2 * u + (1 - b2) * grad ** 2
        v = v - lr * (m / (1 - b1 ** t)) / (np.sqrt(u / (1 - b2 ** t)) + eps)
    delta = r + gamma * v[sn] - v[s]
    return v, float(w @ chi2_f_star(delta) + mu0 @ v)


def idve_engines(steps: int, rounds: int = 3) -> dict:
    """Median microseconds per Adam step of tabular IDVE's two phases, NumPy reference against the compiled
    loops, measured interleaved (numpy, jit, numpy, jit, ...) on a setting-1 dataset with 50% expert data."""
    from algorithms.tabular import idve

    cfg = idve.IDVEConfig()
    ds = make_dataset(get_layout("setting1"), 0.5, 1)
    table = transition_table(ds, expert_weight=cfg.expert_weight)
    mu0 = idve.initial_weights(table, cfg.initial, cfg.gamma)
    start = terminal_values(table.mdp, cfg.gamma)
    rv = idve.solve_reward_value_adam(table, start, cfg.lam, mu0, cfg.reward_warmup_steps, cfg.lr, gamma=cfg.gamma)
    delta_r = idve.reward_advantage(table, rv, cfg.gamma)
    violations = idve.paper_violation_set(table)
    expert_w, sub_w = idve.part_weights(table, ds, cfg.expert_weight)

    def reward(engine, n):
        idve.solve_reward_value_adam(table, start, cfg.lam, mu0, n, cfg.lr, gamma=cfg.gamma, engine=engine)

    def cost(engine, n):
        idve.solve_cost_value_adam(table, delta_r, cfg.alpha, n, cfg.lr, "paper", table.expert, violations,
                                   expert_w, sub_w * violations, cfg.expert_weight, cfg.gamma, engine=engine)

    times = {}
    for name, fn in (("reward", reward), ("cost", cost)):
        fn("jit", 10)                                   # compile outside the timing
        for _ in range(rounds):
            for engine in ("numpy", "jit"):
                t0 = time.perf_counter()
                fn(engine, steps)
                times.setdefault(f"{name}_{engine}_us", []).append((time.perf_counter() - t0) / steps * 1e6)
    out = {k: float(np.median(v)) for k, v in times.items()}
    for name in ("reward", "cost"):
        out[f"{name}_jit_speedup"] = out[f"{name}_numpy_us"] / out[f"{name}_jit_us"]
    return out


def stacked_engines(steps: int, sizes=(15, 45), rounds: int = 3) -> dict:
    """Microseconds per problem-step of the V^r phase (50k-step warm-up's kernel) for B problems of setting 1, one by
    one (``adam_jit.adam_reward``) against stacked (``adam_jit.adam_reward_stacked``), interleaved; and whether every
    problem's values are the same bits."""
    from algorithms.tabular import idve

    cfg = idve.IDVEConfig()
    out = {}
    for n in sizes:
        datasets = [make_dataset(get_layout("setting1"), f, seed) for seed in range(1, n + 1)
                    for f in (0.1, 0.5, 1.0)][:n]
        tables = [transition_table(d, expert_weight=cfg.expert_weight) for d in datasets]
        mu0s = [idve.initial_weights(t, cfg.initial, cfg.gamma) for t in tables]
        starts = [terminal_values(t.mdp, cfg.gamma) for t in tables]
        stack = idve._Stack(tables)
        none = [None] * n

        def alone(k, tables=tables, mu0s=mu0s, starts=starts):
            return [idve.solve_reward_value_adam(t, s, cfg.lam, m, k, cfg.lr, gamma=cfg.gamma)
                    for t, s, m in zip(tables, starts, mu0s)]

        def stacked(k, stack=stack, tables=tables, mu0s=mu0s, starts=starts, none=none):
            return idve._reward_phase(stack, tables, starts, [cfg.lam] * len(tables), mu0s, k, cfg.lr, none, none,
                                      cfg.gamma)

        alone(10), stacked(10)                          # compile outside the timing
        times = {"alone": [], "stacked": []}
        for _ in range(rounds):
            for name, fn in (("alone", alone), ("stacked", stacked)):
                t0 = time.perf_counter()
                values = fn(steps)
                times[name].append((time.perf_counter() - t0) / (steps * n) * 1e6)
                if name == "alone":
                    reference = values
        same = all(a.tobytes() == b.tobytes() for a, b in zip(reference, values))
        a_us, s_us = float(np.median(times["alone"])), float(np.median(times["stacked"]))
        out[f"B{n}"] = {"alone_us": a_us, "stacked_us": s_us, "speedup": a_us / s_us, "bit_identical": same}
    return out


def table1_wall(root: Path, results: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "bench.run", "table1", "--results", results, "--out", results], cwd=root,
                   check=True, capture_output=True)
    return time.perf_counter() - t0


def table1_before_after(before: str) -> dict:
    """``bench.run table1`` from scratch at ``before`` and here (clean copies from ``git archive``: no numba cache)."""
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "before"
        old.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", before], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
        here = Path(tmp) / "here"
        here.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "stash", "create"], capture_output=True, text=True)
        rev = archive.stdout.strip() or "HEAD"          # the working tree as it is, uncommitted changes too
        tree = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(here)], input=tree, check=True)
        before_s = table1_wall(old, str(Path(tmp) / "res-before"))
        after_s = table1_wall(here, str(Path(tmp) / "res-after"))
    return {"before_rev": before, "table1_before_s": before_s, "table1_after_s": after_s,
            "table1_speedup": before_s / after_s}


BEFORE = "7d15880"     # the last commit before the stacked solve (issue 32)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--adam-steps", type=int, default=50_000)
    p.add_argument("--engine-steps", type=int, default=20_000, help="steps per IDVE phase and engine (default 20000)")
    p.add_argument("--stack-steps", type=int, default=5_000, help="V^r steps per stacked measurement (default 5000)")
    p.add_argument("--no-table1", action="store_true", help="skip the end-to-end table1 runs")
    p.add_argument("--before", default=BEFORE, help=f"the revision table1 is compared with (default {BEFORE})")
    args = p.parse_args()
    limit_threads(1)
    table = transition_table(make_dataset(get_layout("setting1"), 1.0, 1))
    t0 = time.perf_counter()
    for _ in range(10):
        sol = solve_reward_value(table, 0.5, ridge=0.0)
    newton_s = (time.perf_counter() - t0) / 10
    t0 = time.perf_counter()
    _, adam_obj = adam_reward_value(table, 0.5, steps=args.adam_steps)
    adam_s = time.perf_counter() - t0
    engines = idve_engines(args.engine_steps)
    stacked = stacked_engines(args.stack_steps)
    table1 = None if args.no_table1 else table1_before_after(args.before)
    out = {"newton_s": newton_s, "newton_objective": sol.objective, "newton_iterations": sol.iterations,
           "adam_steps": args.adam_steps, "adam_s": adam_s, "adam_objective": adam_obj,
           "adam_over_newton_time": adam_s / newton_s, **engines, "stacked": stacked, "table1": table1,
           "load_average": list(os.getloadavg()), "cpus": os.cpu_count()}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"Eq 13, setting1 100% expert: Newton {newton_s * 1e3:.1f} ms ({sol.iterations} iterations, objective "
              f"{sol.objective:.6f}); Adam x{args.adam_steps} {adam_s:.2f} s (objective {adam_obj:.6f}); "
              f"ratio {adam_s / newton_s:.0f}x")
        print(f"IDVE Adam phases, us/step (numpy / jit): V^r {engines['reward_numpy_us']:.1f} / "
              f"{engines['reward_jit_us']:.1f} (x{engines['reward_jit_speedup']:.1f}), V^c "
              f"{engines['cost_numpy_us']:.1f} / {engines['cost_jit_us']:.1f} (x{engines['cost_jit_speedup']:.1f})")
        for name, r in stacked.items():
            print(f"stacked V^r phase, {name[1:]} problems of setting 1, us per problem-step (alone / stacked): "
                  f"{r['alone_us']:.2f} / {r['stacked_us']:.2f} (x{r['speedup']:.1f}), bit for bit the same: "
                  f"{r['bit_identical']}")
        if table1 is not None:
            print(f"bench.run table1 from scratch (300 runs, 2 workers, incl. start-up and numba compile): "
                  f"{table1['before_rev']} {table1['table1_before_s']:.1f} s, here {table1['table1_after_s']:.1f} s "
                  f"(x{table1['table1_speedup']:.1f})")
        print(f"load average {out['load_average'][0]:.1f} on {out['cpus']} CPUs (shared: compare the ratios)")


if __name__ == "__main__":
    from bench.options.checks import exit_with

    exit_with(main)      # a reader of stdout that went away: quiet, exit 141
