"""The continuous Table 1 (issue 31): Section 6.2's transfer test on a 2-D point robot (``envs.arena``).

One run = (method, layout, profile), its seeds stacked, as a Table 2 run (``ContinuousRun``: the same method
registry, training loop, config overrides, plug-ins and record shape); it adds the transfer:

1. train on the layout's offline data (``offline_data.arena``) with the training loop of Table 2, and evaluate in
   the training setting (success, violation, reward);
2. transfer (``algorithms.deep.transfer``): the learned cost frozen, a fresh reward side and actor trained
   offline for ``transfer_steps`` on the same transitions relabelled with the transfer goal's reward, rolled out
   from the transfer starts; beside it the planner's safe reward (``offline_data.arena.planner_reward``);
3. the learned constraint over the arena (``flag_map``: per point, the share of seeds x 8 directions whose move
   into the point has delta^c > 0, the moves the reward side and the actor drop), for Figure ``fig_arena``.

Records: ``results/arena/<method>/arena-<layout>/seeds1-5/<key hash>/record.json``. Rendered by
``bench.render.table1c``, judged by ``bench.verdicts.claims_arena``, declared by ``bench.targets.arena``.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.options import checks as cli
from bench.runs import continuous as cont
from bench.runs.continuous import ContinuousRun, Profile
from bench.runs.continuous_weights import discard_damaged_checkpoint
from core.io import config_hash
from core.provenance import git_commit, machine, versions

IDVE_VARIANTS = ("idve", "idve_code")
METRICS = ("reward", "success_rate", "violation_rate")
HARNESS_VERSION = 1
MAP_POINTS = 28           # the flag map's resolution per axis (4 points a cell on a 7x7 arena)


@dataclass(frozen=True)
class ArenaProfile(Profile):
    transfer_steps: int = 0

    def key(self) -> dict:
        return {**super().key(), "transfer_steps": self.transfer_steps}


def _overrides(steps: int, hidden=(64, 64), batch=256) -> tuple:
    # reward_scale: f-DVL's recipe for every method that has the field (IDVE's paper config reads the rewards as
    # recorded): with -1 a step, chi2 actor weights stay near 1 and the actor clones the random walks (measured on
    # setting 2's transfer with the true cost frozen, 2 seeds, 4k updates: 50% success unscaled, 100% scaled)
    return (("hidden", hidden), ("batch_size", batch), ("warmup_steps", steps // 5), ("refresh_every", 100),
            ("candidates", 256), ("violation_k", 64), ("buffer_size", 4096), ("total_steps", steps),
            ("reward_scale", "return_range"))


ARENA_PROFILES = {
    # canonical: chosen so that the whole table (4 settings x 5 methods x 5 seeds) fits 1 h on 2 cores
    "standard": ArenaProfile("standard", 4000, 2000, 10, 5, _overrides(4000), transfer_steps=4000,
                             expected="4k + 4k (transfer) updates x 5 seeds, 2x64 networks"),
    # the doubling check of the canonical budget (issue 31 item 6)
    "double": ArenaProfile("double", 8000, 4000, 10, 5, _overrides(8000), transfer_steps=8000,
                           expected="twice the standard profile's updates"),
    "smoke": ArenaProfile("smoke", 40, 20, 1, 1, (("hidden", (16, 16)), ("batch_size", 32), ("warmup_steps", 20),
                                                  ("refresh_every", 10), ("candidates", 64), ("violation_k", 16),
                                                  ("buffer_size", 64), ("total_steps", 40)),
                          transfer_steps=20, expected="seconds per run (tests)"),
}


def get_profile(name: str) -> ArenaProfile:
    if name not in ARENA_PROFILES:
        raise ValueError(f"unknown profile {name!r} for table1c: use one of {', '.join(ARENA_PROFILES)}")
    return ARENA_PROFILES[name]


def task_name(layout: str) -> str:
    from envs.arena import as_layout

    return f"arena-{as_layout(layout).name}"


@dataclass(frozen=True)
class ArenaRun(ContinuousRun):
    layout: str = "setting1"            # a built-in setting or a layout JSON file

    HARNESS_MODULES = ("algorithms.deep.train", "algorithms.deep.transfer", "envs.arena", "envs.gridworld",
                       "core.seeding", "offline_data.arena")

    def seeds(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + get_profile(self.profile).seeds))

    def config(self):
        from bench.options import overrides as config_mod

        base = self.passport().default_config()
        fields = set(base.__dataclass_fields__)
        cfg = config_mod.apply(self.method, base, {k: v for k, v in get_profile(self.profile).overrides
                                                   if k in fields})
        return config_mod.apply(self.method, cfg, dict(self.extra))

    def layout_json(self) -> dict:
        from envs.arena import as_layout

        return as_layout(self.layout).to_json()

    def key(self) -> dict:
        from offline_data.arena import arena_identity

        return {"method": self.method, "version": self.passport().version, "task": self.task,
                "layout": self.layout_json(), "profile": get_profile(self.profile).key(), "seeds": self.seeds(),
                "config": self.config().to_dict(), "harness": HARNESS_VERSION, "data": arena_identity(self.layout)}

    def folder(self) -> Path:
        s = self.seeds()
        return (Path(self.results) / "arena" / self.method / self.task / f"seeds{s[0]}-{s[-1]}"
                / config_hash(self.key()))

    def progress(self):
        last = self._last_checkpoint()
        return None if last is None else (min(last[0] / get_profile(self.profile).steps, 1.0), last[1])

    def progress_note(self) -> str:
        last = self._last_checkpoint()
        return "" if last is None else f"step {last[0]} of {get_profile(self.profile).steps} at its last checkpoint"

    def execute(self, on_eval=None) -> dict:
        return cont.execute(self, on_eval, trainer=train_arena)


def env_fn(layout: str, transfer: bool):
    from envs.arena import PointArenaEnv, as_layout

    lay = as_layout(layout)
    return lambda: PointArenaEnv(lay, transfer=transfer)


def flag_map(agent, shape, points: int = MAP_POINTS) -> list:
    """[points x points]: per point p of the arena, the share of (seed, direction) pairs whose move into p (from
    p - step * d, with action d, the 8 unit directions at full speed) has a learned delta^c > 0."""
    import torch

    from envs.arena import STEP_SIZE

    rows, cols = shape
    r = (np.arange(points) + 0.5) * rows / points
    c = (np.arange(points) + 0.5) * cols / points
    grid = np.stack(np.meshgrid(r, c, indexing="ij"), -1).reshape(-1, 2)
    dirs = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc], dtype=float)
    obs = (grid[:, None, :] - STEP_SIZE * dirs[None]).reshape(-1, 2)
    act = np.broadcast_to(dirs[None], (len(grid), 8, 2)).reshape(-1, 2)
    k = len(agent.seeds)
    o = torch.as_tensor(obs, dtype=torch.float32, device=agent.device)[None].expand(k, -1, -1)
    a = torch.as_tensor(act, dtype=torch.float32, device=agent.device)[None].expand(k, -1, -1)
    batch = {"observations": o, "actions": a, "next_observations": o + STEP_SIZE * a,
             "terminals": torch.zeros(o.shape[:2], device=agent.device)}
    with torch.no_grad():
        flagged = (agent.reward_side_cost(batch) > 0).float().cpu().numpy()       # [K, points^2 * 8]
    share = flagged.reshape(k, len(grid), 8).mean(axis=(0, 2)).reshape(points, points)
    return np.round(share, 4).tolist()


def degenerate_seeds(record: dict) -> list[dict]:
    """Seeds of a cost-learning run whose learned constraint is degenerate at the last evaluation (the IDVE family's
    ``diagnostics``, as ``bench.measure.seed_scores`` reads them for Table 2): it forbids the expert (more than half
    of the
    expert's moves flagged) or it never switches on (no move of the data flagged)."""
    hist = record.get("history") or []
    diag = (hist[-1].get("diagnostics") or {}) if hist else {}
    expert, batch = diag.get("expert_flagged_share") or [], diag.get("batch_flagged_share") or []
    out = []
    for i, seed in enumerate(record.get("seeds", [])):
        if i < len(expert) and expert[i] > 0.5:
            out.append({"seed": seed, "why": f"{100 * expert[i]:.0f}% of the expert's moves flagged"})
        elif i < len(batch) and batch[i] == 0.0:
            out.append({"seed": seed, "why": "the learned cost never switches on (no move of the data flagged)"})
    return out


def train_arena(run: ArenaRun, on_eval=None) -> dict:
    import torch

    from algorithms.deep.common import OfflineData
    from algorithms.deep.registry import pending_definitions
    from algorithms.deep.train import train
    from algorithms.deep.transfer import COST_SIDE, NOT_RETRAINED, evaluate_success, retrain, transfer_kind
    from core.runtime import pick_device
    from offline_data.arena import arena_data, arena_identity, is_builtin, planner_reward, relabel

    prof = get_profile(run.profile)
    cfg = run.config()
    record = {"method": run.method, "task": run.task, "layout": run.layout_json(), "profile": run.profile,
              "seeds": run.seeds(), "config": cfg.to_dict(), "key_hash": run.key_hash(), "key": run.key(),
              "code_hash": run.code_hash(), "data": arena_identity(run.layout), "git_commit": git_commit(),
              "versions": versions(), "machine": machine()}
    t0 = time.perf_counter()
    try:
        if not is_builtin(run.layout):     # made here, minutes for many walks: said before it starts
            from envs.arena import as_layout

            lay = as_layout(run.layout)
            walks = lay.walks_from_start + sum(n for _, n in lay.walk_starts)
            cli.stderr_line(f"[{run.task}] [{run.method}] making the arena data of {run.layout} ({walks} random walks; "
                            "once per process; a built-in setting's is shipped)")
        expert, sub = arena_data(run.layout)
        if run.force:
            run.checkpoint().unlink(missing_ok=True)
        device = pick_device()
        data = OfflineData(expert, sub, device)
        if not run.force:      # a checkpoint that does not load would fail the run at every retry
            discard_damaged_checkpoint(run, cfg, data, device)
        with pending_definitions([run.method] if run.pending else []):
            out = train(run.method, cfg, data, env_fn(run.layout, False), run.seeds(), prof.steps,
                        prof.eval_every, prof.eval_episodes, checkpoint=run.checkpoint(), device=device,
                        log=lambda m: cli.stderr_line(f"[{run.task}] {m}"), on_eval=on_eval)
        record["status"], record["history"] = out["status"], out["history"]
        if out["status"] != "ok":
            record["error"] = out["error"]
        else:
            agent = out["agent"]
            record["final"] = out["final"]
            record["training"] = evaluate_success(agent, env_fn(run.layout, False), prof.eval_episodes, 20_000)
            cls = run.passport().agent_class()
            kind = transfer_kind(cls)
            record["transfer_kind"] = kind
            if kind == COST_SIDE:
                record["flag_map"] = flag_map(agent, expert_shape(run))
            t1 = time.perf_counter()
            if kind == NOT_RETRAINED:
                moved = agent
            else:
                tdata = OfflineData(relabel(expert, run.layout), relabel(sub, run.layout), device)
                moved = retrain(cls, cfg, tdata, run.seeds(), prof.transfer_steps, device,
                                agent.reward_side_cost if kind == COST_SIDE else None)
            record["transfer"] = evaluate_success(moved, env_fn(run.layout, True), prof.eval_episodes, 30_000)
            record["transfer_wall_s"] = time.perf_counter() - t1
            record["planner"] = {"training": planner_reward(run.layout, False), "transfer": planner_reward(run.layout)}
            moved_mean = record["transfer"]["mean"]
            cli.stderr_line(f"[{run.task}] [{run.method}] transfer ({kind}): success {moved_mean['success_rate']:.2f} "
                            f"violation {moved_mean['violation_rate']:.2f}")
        record["degenerate_seeds"] = degenerate_seeds(record)
        record["degenerate"] = bool(record["degenerate_seeds"])
        record["device"] = str(device)
        del out
        torch.cuda.empty_cache() if torch.cuda.is_available() else None
    except Exception as exc:
        record.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                       "traceback": traceback.format_exc()})
    record["wall_s"] = record["train_wall_s"] = time.perf_counter() - t0
    return record


def expert_shape(run: ArenaRun) -> tuple[int, int]:
    return tuple(run.layout_json()["shape"])
