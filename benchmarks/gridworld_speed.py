"""Speed of the gridworld half, measured in one run on this machine (a benchmark, not a test).

1. The exact Newton solver of Eq 13 against the authors' schedule for the same objective
   (full-batch Adam, lr 1e-2, 50,000 steps), on one setting-1 dataset: time ratio and the
   objective each reaches.
2. Tabular IDVE's Adam phases (``algorithms/tabular/idve.py``), the compiled loops (``engine="jit"``,
   ``adam_jit.py``) against the NumPy reference (``engine="numpy"``), interleaved: microseconds per step of
   the V^r phase (Eq 13) and the V^c phase (Eq 12), and the ratios.
3. ``bench.run table1`` end to end into a fresh results folder (2 workers), wall time (``--no-table1`` skips it).

    .venv/bin/python benchmarks/gridworld_speed.py [--json] [--no-table1]
"""

from __future__ import annotations

import argparse
import json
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


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--adam-steps", type=int, default=50_000)
    p.add_argument("--engine-steps", type=int, default=20_000, help="steps per IDVE phase and engine (default 20000)")
    p.add_argument("--no-table1", action="store_true", help="skip the end-to-end table1 run")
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
    table1_s = None
    if not args.no_table1:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "bench.run", "table1", "--results", tmp, "--out", tmp], cwd=ROOT,
                           check=True, capture_output=True)
            table1_s = time.perf_counter() - t0
    out = {"newton_s": newton_s, "newton_objective": sol.objective, "newton_iterations": sol.iterations,
           "adam_steps": args.adam_steps, "adam_s": adam_s, "adam_objective": adam_obj,
           "adam_over_newton_time": adam_s / newton_s, **engines, "table1_wall_s": table1_s}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"Eq 13, setting1 100% expert: Newton {newton_s * 1e3:.1f} ms ({sol.iterations} iterations, objective "
              f"{sol.objective:.6f}); Adam x{args.adam_steps} {adam_s:.2f} s (objective {adam_obj:.6f}); "
              f"ratio {adam_s / newton_s:.0f}x")
        print(f"IDVE Adam phases, us/step (numpy / jit): V^r {engines['reward_numpy_us']:.1f} / "
              f"{engines['reward_jit_us']:.1f} (x{engines['reward_jit_speedup']:.1f}), V^c "
              f"{engines['cost_numpy_us']:.1f} / {engines['cost_jit_us']:.1f} (x{engines['cost_jit_speedup']:.1f})")
        if table1_s is not None:
            print(f"bench.run table1 from scratch (180 runs, 2 workers, incl. start-up): {table1_s:.1f} s")


if __name__ == "__main__":
    main()
