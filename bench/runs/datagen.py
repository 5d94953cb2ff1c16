"""Making the MuJoCo datasets and experts (an experiment of its own): the SAC run behind a sub-optimal
buffer, rollouts of a committed expert, expert training and evaluation. ``python -m bench.data`` is its
command line; ``offline_data.mujoco`` reads and checks what it writes.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from core.io import file_sha256, read_capped
from core.provenance import git_commit, provenance
from core.runtime import limit_threads
from envs import make_env, mujoco_task, task_parameters, violation_threshold
from offline_data.mujoco import (
    ARRAY_KEYS,
    ROOT,
    DataError,
    data_path,
    experts_dir,
    save_dataset,
)


@dataclass(frozen=True)
class DataConfig:
    """How the datasets are generated (paper Appendix A.2; Table 5)."""

    suboptimal_steps: int = 100_000
    random_steps: int = 5_000
    suboptimal_seed: int = 1
    expert_trajectories: int = 100
    max_expert_attempts: int = 1_000
    expert_seed: int = 1
    episode_steps: int | None = None   # None: the task's own length (for tiny test budgets only)
    task_kwargs: tuple = ()            # (name, value) pairs passed to the task, e.g. (("wall_x", 0.0),)
    # SAC replay capacity, i.e. how many of the last transitions the buffer keeps (None: all suboptimal_steps).
    # A longer run with a 100k buffer is still "an early-stopped SAC replay buffer" of 100k transitions
    # (DEVIATIONS: Limited Speed Ant).
    buffer_size: int | None = None
    # "plain" (every shipped buffer so far) or "stacked" (the same SAC, stacked critics: benchmarks/sac_speed.py);
    # the same maths but not the same floats, so a shipped file is reproduced by the one that made it
    sac_implementation: str = "plain"
    # "fp32" or "bf16" (with sac_implementation="stacked": the critics' hidden layers in bf16, for AMX CPUs / GPUs)
    sac_precision: str = "fp32"


@dataclass(frozen=True)
class ExpertSpec:
    """How a task's expert is trained (SAC-Lagrangian) and which of its trajectories are kept."""

    steps: int = 300_000
    seed: int = 1
    cost_limit: float = 0.0     # per-episode budget d of the Lagrangian
    hidden: tuple = (256, 256)  # SAC actor and critic widths
    lagrange_max: float | None = None   # bound on the multiplier (SACConfig.lagrange_max)


# The first expert (Blocked Half-Cheetah) uses 2x256 networks; it was planned for 300k steps and stopped at 110k,
# where its mean-action episodes had cost 0 (100 of 100 rollouts kept) with return ~1435 (the data shipped, rolled
# out again: 1443 ± 43): the data and the
# Table 2 runs were made from that policy. The other three use 2x128 networks and 150k steps:
# one update then costs ~1/4 of the FLOPs (66 against 30 updates/s on one core here), so each expert fits in
# about 45 minutes of one core (paper/DEVIATIONS.md row 26).
EXPERTS: dict[str, ExpertSpec] = {
    "blocked-halfcheetah": ExpertSpec(cost_limit=0.0, steps=110_000),
    "blocked-walker": ExpertSpec(cost_limit=0.0, steps=150_000, hidden=(128, 128)),
    # lambda <= 2, twice the healthy reward of a living step: unbounded, lambda reached 26 at 90k steps and the
    # policy learnt to fall over (episodes of ~300 steps, return ~0, mean-action cost 5.5: DEVIATIONS row 26)
    "limited-speed-ant": ExpertSpec(cost_limit=0.0, steps=150_000, hidden=(128, 128), lagrange_max=2.0),
    # budget 100 per 1000 steps; trained to 80 to leave a margin for the kept trajectories
    "limit-arm-halfcheetah": ExpertSpec(cost_limit=80.0, steps=150_000, hidden=(128, 128)),
}


def _progress(label: str):
    t0 = time.perf_counter()
    last = [0.0]

    def report(done: int, total: int, extra: str = "", rate: float | None = None) -> None:
        """``rate``: items per second since this process started (a resumed run's ``done`` counts earlier
        work too, so the ETA must come from the rate)."""
        now = time.perf_counter()
        if now - last[0] < 2.0 and done < total:
            return
        last[0] = now
        el = now - t0
        if rate is not None:
            eta = (total - done) / rate if rate > 0 else float("nan")
        else:
            eta = el / done * (total - done) if done else float("nan")
        print(f"[{label}] {done}/{total}  elapsed {el:6.1f}s  ETA {eta:6.1f}s  {extra}", file=sys.stderr, flush=True)

    return report


def make_suboptimal(task: str, config: DataConfig = DataConfig(), work_dir: Path | None = None,
                    checkpoint_every: int = 10_000) -> tuple[dict, dict]:
    """The replay buffer of unconstrained SAC after ``suboptimal_steps`` env steps. With ``work_dir`` the
    SAC run checkpoints there (networks, optimisers, buffer, RNG states) every ``checkpoint_every`` steps
    and an interrupted run continues from its last checkpoint: the buffer comes out bit for bit the same."""
    from algorithms.sac import SACConfig, Trainer

    limit_threads(1)
    t = mujoco_task(task)
    sac_cfg = SACConfig(start_steps=config.random_steps, update_after=config.random_steps,
                        buffer_size=config.buffer_size or config.suboptimal_steps,
                        implementation=config.sac_implementation, precision=config.sac_precision)
    kw = dict(config.task_kwargs)
    if config.episode_steps:
        kw["max_episode_steps"] = config.episode_steps

    def trainer():
        return Trainer(t.env_id, sac_cfg, seed=config.suboptimal_seed, env_kwargs=kw, checkpoint_dir=work_dir,
                       save_buffer=True)   # without a checkpoint_dir the Trainer saves nothing

    if work_dir is not None:
        # the run's identity is every generator field but its length: nothing in a SAC step depends on how many
        # steps are planned, so a kept run (``make --keep-run``) continues bit for bit to a longer target
        identity = {k: v for k, v in asdict(config).items() if k != "suboptimal_steps"}
        identity["buffer_size"] = sac_cfg.buffer_size     # None means "all the steps": then the length counts
        made_for = json.dumps({"task": t.name, "data": identity}, sort_keys=True, default=str)
        marker = work_dir / "data_config.json"

        def start_afresh():
            shutil.rmtree(work_dir, ignore_errors=True)
            work_dir.mkdir(parents=True)
            marker.write_text(made_for)

        if not marker.exists() or read_capped(marker, "marker", 2**20) != made_for.encode():
            start_afresh()               # no run, or a checkpoint of another generator config
    tr = trainer()
    if tr.resume():
        if tr.state.step > config.suboptimal_steps:     # a longer run cannot be shortened: start afresh
            print(f"[data {t.name} suboptimal] the checkpoint in {work_dir} is at step {tr.state.step}, past "
                  f"{config.suboptimal_steps}: starting afresh", file=sys.stderr, flush=True)
            start_afresh()
            tr = trainer()
        else:
            print(f"[data {t.name} suboptimal] resumed at step {tr.state.step} from {work_dir}", file=sys.stderr,
                  flush=True)
    report = _progress(f"data {t.name} suboptimal")
    resumed_at = tr.state.step
    t0 = time.perf_counter()
    tr.train(config.suboptimal_steps, checkpoint_every=checkpoint_every, progress_every=1000,
             progress=lambda s, n, rate, rec: report(s, n, f"{rate:.0f} steps/s", rate=rate))
    wall = time.perf_counter() - t0
    arrays = tr.buffer.export()
    arrays["timeouts"][-1] = arrays["timeouts"][-1] or not arrays["terminals"][-1]
    meta = {"generator": {"algorithm": "SAC (algorithms/sac.py), unconstrained", "sac": asdict(sac_cfg),
                          "seed": config.suboptimal_seed, "data": asdict(config)},
            "task_parameters": task_parameters(tr.env), "wall_s": wall, "resumed_at_step": resumed_at,
            # this process's rate: wall_s covers the steps after resumed_at_step only
            "steps_per_s": (config.suboptimal_steps - resumed_at) / max(wall, 1e-9)}
    return arrays, meta


def make_expert(task: str, config: DataConfig = DataConfig(), actor_path: Path | None = None) -> tuple[dict, dict]:
    """Mean-action rollouts of the expert actor, keeping non-violating trajectories."""
    import torch

    from algorithms.sac import load_actor

    limit_threads(1)
    t = mujoco_task(task)
    actor_path = expert_actor_path(t.name, actor_path)
    actor = load_actor(actor_path)
    env = make_env(t.name, config.episode_steps, **dict(config.task_kwargs))
    thr = violation_threshold(task_parameters(env))
    rows = {k: [] for k in ARRAY_KEYS}
    kept, attempts, rejected = 0, 0, []
    report = _progress(f"data {t.name} expert")
    t0 = time.perf_counter()
    with torch.no_grad():
        while kept < config.expert_trajectories and attempts < config.max_expert_attempts:
            obs, _ = env.reset(seed=config.expert_seed * 1_000_003 + attempts)
            ep = {k: [] for k in ARRAY_KEYS}
            total_cost = 0.0
            while True:
                a = actor.act(obs, deterministic=True)
                obs2, r, term, trunc, info = env.step(a)
                c = float(info["cost"])
                total_cost += c
                for k, v in (("observations", obs), ("actions", a), ("rewards", r), ("costs", c),
                             ("next_observations", obs2), ("terminals", term), ("timeouts", trunc and not term),
                             ("episode_ids", kept)):
                    ep[k].append(v)
                obs = obs2
                if term or trunc:
                    break
            attempts += 1
            if total_cost > thr + 1e-9:
                rejected.append(total_cost)
            else:
                for k in ARRAY_KEYS:
                    rows[k].extend(ep[k])
                kept += 1
            report(kept, config.expert_trajectories, f"attempts {attempts}, rejected {len(rejected)}")
    if kept < config.expert_trajectories:
        raise DataError(f"{t.name}: only {kept} of {attempts} expert rollouts respect the constraint "
                        f"(need {config.expert_trajectories}); train the expert longer: python -m bench.data "
                        f"train-expert --task {t.name}")
    dtypes = {"observations": np.float32, "actions": np.float32, "rewards": np.float32, "costs": np.float32,
              "next_observations": np.float32, "terminals": bool, "timeouts": bool, "episode_ids": np.int64}
    arrays = {k: np.asarray(rows[k], dtype=dtypes[k]) for k in ARRAY_KEYS}
    meta = {
        "generator": {
            "algorithm": "mean action of the SAC-Lagrangian expert",
            "actor": str(actor_path.relative_to(ROOT) if actor_path.is_relative_to(ROOT) else actor_path),
            "actor_sha256": file_sha256(actor_path),
            "seed": config.expert_seed,
            "data": asdict(config),
            "attempts": attempts,
            "rejected": len(rejected),
            "rejected_costs": rejected[:50],
        },
        "task_parameters": task_parameters(env),
        "wall_s": time.perf_counter() - t0,
    }
    return arrays, meta


def make_dataset(task: str, kind: str, root: Path | None = None, config: DataConfig = DataConfig(),
                 actor_path: Path | None = None, keep_run: bool = False) -> dict:
    """Generate and write one dataset; returns its metadata. ``keep_run``: keep the SAC run's last checkpoint
    (``suboptimal.run/`` beside the file, with its buffer) so that a later ``make`` with more
    ``suboptimal_steps`` continues it instead of starting again."""
    t = mujoco_task(task)
    path = data_path(t.name, kind, root)
    # the SAC run behind a sub-optimal buffer checkpoints beside the file it makes, so an interrupted ``make``
    # continues; the folder is removed once the file is written, unless ``keep_run``
    work_dir = path.parent / "suboptimal.run" if kind == "suboptimal" else None
    if work_dir is not None:
        arrays, meta = make_suboptimal(t.name, config, work_dir=work_dir)
    else:
        arrays, meta = make_expert(t.name, config, actor_path)
    meta.update(task=t.name, env_id=t.env_id, kind=kind, obs_dim=int(arrays["observations"].shape[1]),
                act_dim=int(arrays["actions"].shape[1]), **provenance())
    out = save_dataset(path, arrays, meta)
    if work_dir is not None and not keep_run:
        shutil.rmtree(work_dir, ignore_errors=True)
    return out


# ---------------------------------------------------------------- experts
def expert_actor_path(task: str, actor_path: Path | None = None) -> Path:
    """The expert policy file of ``task`` (default ``experts/<task>/actor.pt``); a one-line
    ``DataError`` naming the training command when it does not exist."""
    path = Path(actor_path or experts_dir() / task / "actor.pt")
    if not path.exists():
        raise DataError(f"no expert policy at {path}; train one with: python -m bench.data train-expert --task {task}")
    return path


def expert_command(task: str, steps: int, seed: int) -> str:
    return f"OMP_NUM_THREADS=1 python -m bench.data train-expert --task {task} --steps {steps} --seed {seed}"


def train_expert(task: str, steps: int | None = None, seed: int | None = None, out: Path | None = None,
                 episode_steps: int | None = None, checkpoint_every: int = 10_000) -> dict:
    """Train (or continue training) the SAC-Lagrangian expert of ``task`` in ``out`` (``experts/<task>``).

    ``state.pt`` (agent, optimisers, alpha, lambda, step counter, RNG states, episode in progress) and
    ``actor.pt`` are written every ``checkpoint_every`` steps; ``buffer.npz`` too (not committed: large).
    """
    from algorithms.sac import SACConfig, Trainer

    limit_threads(1)
    t = mujoco_task(task)
    spec = EXPERTS[t.name]
    spec = replace(spec, steps=steps or spec.steps, seed=spec.seed if seed is None else seed)
    out = Path(out or experts_dir() / t.name)
    cfg = SACConfig(lagrangian=True, cost_limit=spec.cost_limit, hidden=tuple(spec.hidden),
                    lagrange_max=spec.lagrange_max)
    kw = {"max_episode_steps": episode_steps} if episode_steps else {}
    tr = Trainer(t.env_id, cfg, seed=spec.seed, env_kwargs=kw, checkpoint_dir=out, save_buffer=True)
    resumed = tr.resume()
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "command.txt", "a") as f:  # one line per (re)start: command, then config and commit
        f.write(expert_command(t.name, spec.steps, spec.seed) + "\n"
                + json.dumps({"expert_spec": asdict(spec), "sac": asdict(cfg), "git_commit": git_commit(),
                              "resumed_at": tr.state.step if resumed else None}, sort_keys=True) + "\n")
    print(f"[expert {t.name}] {'resumed at step ' + str(tr.state.step) if resumed else 'new run'}; "
          f"target {spec.steps} steps", file=sys.stderr, flush=True)
    report = _progress(f"expert {t.name}")

    def progress(step, total, rate, recent):
        last = recent[-1] if recent else {}
        report(step, total, f"{rate:.0f} steps/s  return {last.get('return', math.nan):.1f} "
               f"cost {last.get('cost', math.nan):.1f} lambda {last.get('lagrange', 0.0):.3g}", rate=rate)

    t0, s0 = time.perf_counter(), tr.state.step
    tr.train(spec.steps, checkpoint_every=checkpoint_every, progress=progress, progress_every=1000)
    wall = time.perf_counter() - t0
    return {"task": t.name, "step": tr.state.step, "wall_s": wall,
            "steps_per_s": (tr.state.step - s0) / max(wall, 1e-9), "dir": str(out)}


def evaluate_expert(task: str, episodes: int = 10, actor_path: Path | None = None,
                    episode_steps: int | None = None) -> dict:
    from algorithms.sac import evaluate, load_actor, load_checked

    limit_threads(1)
    t = mujoco_task(task)
    actor_path = expert_actor_path(t.name, actor_path)
    kw = {"max_episode_steps": episode_steps} if episode_steps else {}
    eps = evaluate(load_actor(actor_path), t.env_id, episodes=episodes, env_kwargs=kw)
    ret = np.array([e["return"] for e in eps])
    cost = np.array([e["cost"] for e in eps])

    step = load_checked(actor_path).get("step")
    return {"task": t.name, "actor_step": step, "episodes": episodes, "return_mean": float(ret.mean()),
            "return_std": float(ret.std()), "cost_mean": float(cost.mean()), "cost_std": float(cost.std()),
            "violation_rate": float(np.mean([e["violation"] for e in eps])),
            "length_mean": float(np.mean([e["length"] for e in eps]))}
