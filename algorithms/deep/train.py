"""The training loop of the continuous methods: K seeds of one method in one process.

Evaluates every ``eval_every`` updates (cumulative reward, cost, feasible reward, violation
rate, and the losses), checkpoints after each evaluation so that an interrupted run resumes
exactly, and stops with a ``failed`` result naming the loss when one turns NaN.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from algorithms.deep.common import OfflineData, load_checkpoint, save_checkpoint
from algorithms.deep.evaluate import evaluate
from algorithms.deep.registry import default_config, get_method  # noqa: F401  (default_config re-exported)


def train(method: str, config, data: OfflineData, env_fn: Callable, seeds: list[int], steps: int, eval_every: int,
          eval_episodes: int = 10, checkpoint: str | Path | None = None, device: torch.device | None = None,
          log: Callable = lambda msg: print(msg, file=sys.stderr, flush=True), eval_max_steps: int | None = None,
          on_eval: Callable | None = None) -> dict:
    """``on_eval(step, evaluation)`` is called after each evaluation; returning True stops the run
    with status ``stopped`` (a tuner's pruner)."""
    device = device or data.device
    cls = get_method(method).agent_class()
    agent = cls(config, data.obs_dim, data.act_dim, seeds, device)
    history: list[dict] = []
    ckpt = Path(checkpoint) if checkpoint else None
    if ckpt is not None and ckpt.exists():
        state = load_checkpoint(ckpt, device)
        agent.load_state_dict(state["agent"])
        history = state["history"]
        log(f"[{method}] resumed at step {agent.step} from {ckpt}")
    t0, start_step = time.perf_counter(), agent.step
    losses: dict = {}
    while agent.step < steps:
        losses = agent.update(data)
        bad = [k for k, v in losses.items() if not math.isfinite(v)]
        if bad:
            return {"status": "failed", "error": f"loss {bad[0]} turned {losses[bad[0]]} at step {agent.step}",
                    "history": history, "agent": agent}
        if agent.step % eval_every == 0 or agent.step == steps:
            ev = evaluate(agent, env_fn, eval_episodes, seed=10_000, max_steps=eval_max_steps)
            entry = {"step": agent.step, "eval": ev, "losses": losses}
            if hasattr(agent, "diagnostics"):      # per seed; measured on fixed samples, no generator draws
                entry["diagnostics"] = agent.diagnostics(data)
            history.append(entry)
            if ckpt is not None:
                save_checkpoint(ckpt, {"agent": agent.state_dict(), "history": history})
            rate = (agent.step - start_step) / max(1e-9, time.perf_counter() - t0)
            eta = (steps - agent.step) / max(rate, 1e-9)
            m = ev["mean"]
            log(f"[{method}] step {agent.step}/{steps}  reward {m['reward']:.1f}  cost {m['cost']:.1f}  "
                f"violation {m['violation_rate']:.2f}  {rate:.1f} updates/s  ETA {eta:.0f}s")
            if on_eval is not None and on_eval(agent.step, ev):
                return {"status": "stopped", "error": f"stopped by the caller at step {agent.step}",
                        "history": history, "agent": agent}
    return {"status": "ok", "history": history, "final": history[-1]["eval"] if history else None, "agent": agent}
