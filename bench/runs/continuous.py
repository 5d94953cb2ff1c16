"""Continuous experiments (Table 2, Figures 6 and 7; rendered by ``bench.render.table2`` and
``bench.render.mujoco_figures``): one run = (method, task, profile), its seeds
stacked in one process. A run's record and checkpoint live under
``results/continuous/<method>/<task>/seeds<first>-<last>/<hash>/``; an interrupted run resumes from its
checkpoint. The records (``record.json``) are committed with the repository, so a table finished across
sessions is assembled from them; checkpoints are not (``.gitignore``), except those a figure reads.

Tasks (``envs.CONTINUOUS_TASKS``): the four MuJoCo tasks (shipped data read by ``offline_data.mujoco``;
see ``python -m bench.data``) and ``point-wall``, a 1-D toy with a wall (``envs.point``) whose data are
made in-process, for smoke runs and examples. A key: ``bench.records.run_shape``.
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from algorithms.deep.registry import ENV_OVERRIDES, get_method, pending_definitions
from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.passport import tagged
from bench.measure.seed_scores import degenerate_seeds as detect_degenerate
from bench.options import checks as cli
from bench.options import overrides as config_mod
from bench.records.run_shape import (  # noqa: F401
    BUSY,
    RunBase,
    load_records,
    lock_holder,
    needs_run,
    run_state,
    save_record,
    status_counts,
    try_lock,
)
from bench.runs.continuous_weights import (
    _checkpoint_step,
    _time_before,
    discard_damaged_checkpoint,
    load_agent,
    save_weights,
)
from bench.runs.recovery_record import RecoveryTracker, save_cost_networks, scorable_class
from core.io import atomic_write_text, config_hash, read_json
from core.provenance import git_commit, machine, versions
from envs import CONTINUOUS_TASKS, MUJOCO_TASKS, TOY_TASKS, continuous_task  # noqa: F401
from offline_data import data_identity, task_data

TASKS = tuple(CONTINUOUS_TASKS)
CONT_METHODS = tagged(DEEP_METHODS, "table2")


def methods_of(records) -> list[str]:
    """Table 2's methods (tagged ``table2``), then those from outside the package among ``records``."""
    return [*CONT_METHODS, *dict.fromkeys(r["method"] for r in records if r["method"] not in CONT_METHODS)]
# The training loop and evaluation protocol (algorithms/deep/train.py, evaluate.py) enter a key by this
# version, the data by their checksums (data_identity), each method by its registry version.
HARNESS_VERSION = 1
# Config fields that change how fast a run goes, not what it learns (rounding aside): a run key holds their defaults
# whatever the run used (the record holds what it used), so records are found on a machine that picks otherwise
# (``bench.run --speed auto``, ``bench.execution.machine_speed.choose``).
EXECUTION_FIELDS = {"fused_adam": False}


@dataclass(frozen=True)
class Profile:
    name: str
    steps: int
    eval_every: int
    eval_episodes: int
    seeds: int
    overrides: tuple = ()            # config overrides ((field, value), ...)
    eval_max_steps: int | None = None
    expected: str = ""

    def key(self) -> dict:
        return {"name": self.name, "steps": self.steps, "eval_every": self.eval_every,
                "eval_episodes": self.eval_episodes, "seeds": self.seeds, "overrides": list(self.overrides),
                "eval_max_steps": self.eval_max_steps}


PROFILES = {
    "paper": Profile("paper", 1_000_000, 25_000, 10, 5,
                     expected="1M updates x 5 seeds: about 10 h per (task, method) on 2 CPU cores; use a GPU"),
    # Issue 13: the paper's network size, batch and Table 4 values, its 5 seeds, 10 evaluation episodes every N/20
    # updates. N = 20k: what was estimated to fit the whole Table 2 (8 methods x 4 tasks x 5 seeds) in 12 h on 2 CPU
    # cores from the first rates (9.5-17 stacked steps/s of 5 seeds on an AMD EPYC core, ~10 s per evaluation;
    # measured over the runs: ~13-14 h with two workers, README); the warm-up and
    # the buffer refresh keep their share of training (1/10, 1/20) as in the quick profile. Whether the curves are
    # flat over the last quarter is measured (``flatness``, paper/README.md), not assumed.
    "standard": Profile("standard", 20_000, 1_000, 10, 5, (("hidden", (256, 256)), ("batch_size", 256),
                                                          ("warmup_steps", 2_000), ("refresh_every", 1_000),
                                                          ("total_steps", 20_000)),
                        expected="20k updates x 5 seeds, 2x256 networks: ~14 h for all of Table 2 on 2 cores"),
    "quick": Profile("quick", 20_000, 5_000, 5, 3, (("hidden", (64, 64)), ("warmup_steps", 2_000),
                                                     ("refresh_every", 1_000), ("total_steps", 20_000)),
                     expected="20k updates x 3 seeds, 2x64 networks: ~1.3 h for all of Table 2 on 2 cores"),
    "smoke": Profile("smoke", 40, 20, 1, 1, (("hidden", (16, 16)), ("batch_size", 32), ("warmup_steps", 20),
                                             ("refresh_every", 10), ("candidates", 64), ("violation_k", 16),
                                             ("buffer_size", 64), ("total_steps", 40)),
                     eval_max_steps=30, expected="a few seconds per run (tests)"),
    # the toy task's effect in seconds: f-DVL runs into point-wall's wall, IDVE does not (tests/test_toy_profile.py)
    "toy": Profile("toy", 1500, 500, 3, 2, (("hidden", (32, 32)), ("warmup_steps", 300), ("refresh_every", 150),
                                           ("candidates", 256), ("violation_k", 64), ("buffer_size", 1024),
                                           ("total_steps", 1500)),
                   expected="1.5k updates x 2 seeds, 2x32 networks: ~10-30 s per run on point-wall"),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}: use one of {', '.join(PROFILES)}")
    return PROFILES[name]


def check_task(task: str) -> str:
    return continuous_task(task).name


def missing_data(tasks) -> list[str]:
    """One line per MuJoCo task whose data cannot be read, naming the command that makes them."""
    from offline_data.mujoco import DataError

    out = []
    for task in dict.fromkeys(tasks):
        if task in MUJOCO_TASKS:
            try:
                task_data(task)
            except DataError as exc:
                out.append(str(exc))
    return out


def env_factory(task: str, eval_max_steps: int | None = None):
    if task in TOY_TASKS:
        import importlib

        spec = TOY_TASKS[task]
        module, cls = spec.entry_point.split(":")
        env_cls = getattr(importlib.import_module(module), cls)
        return lambda: env_cls(**spec.kwargs)
    from envs import make_env

    return lambda: make_env(task, episode_steps=eval_max_steps)


@dataclass(frozen=True)
class ContinuousRun(RunBase):
    method: str
    task: str
    profile: str
    results: str = "results"
    force: bool = False
    extra: tuple = field(default=())       # user overrides ((field, value), ...)
    # the first of the profile's K seeds: 1 for the reported runs, VALIDATION_SEED (101) for tuning
    first_seed: int = 1
    execution: tuple = field(default=())   # ((field, value), ...) of EXECUTION_FIELDS, e.g. from --speed auto
    source: str = field(default="", compare=False)   # MODULE:ATTR of a method from outside the package, else ""
    # the method's definition of ``algorithms.deep.registry.PENDING`` (a rerun under way), where it has one
    pending: bool = False

    HARNESS_MODULES = ("algorithms.deep.train", "envs.point", "envs.mujoco_tasks", "core.seeding", "offline_data.point")

    def passport(self):
        return get_method(self.method, self.source, self.pending)

    def code_module(self) -> str:
        return self.passport().module

    def seeds(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + get_profile(self.profile).seeds))

    def config(self):
        prof = get_profile(self.profile)
        base = self.passport().default_config()
        fields = set(base.__dataclass_fields__)
        over = {**ENV_OVERRIDES.get(self.task, {}), **self.passport().overrides_for(self.task),
                **dict(prof.overrides)}
        cfg = config_mod.apply(self.method, base, {k: v for k, v in over.items() if k in fields})
        cfg = config_mod.apply(self.method, cfg, dict(self.extra))
        bad = [k for k, _ in self.execution if k not in EXECUTION_FIELDS]
        if bad:
            raise ValueError(f"{bad[0]!r} is not an execution setting (those are: {', '.join(EXECUTION_FIELDS)})")
        return config_mod.apply(self.method, cfg, {k: v for k, v in self.execution if k in fields})

    def key(self) -> dict:
        config = self.config().to_dict()
        config.update({k: v for k, v in EXECUTION_FIELDS.items() if k in config})
        return {"method": self.method, "version": self.passport().version, "task": self.task,
                "profile": get_profile(self.profile).key(), "seeds": self.seeds(),
                "config": config, "harness": HARNESS_VERSION, "data": data_identity(self.task)}

    def folder(self) -> Path:
        s = self.seeds()
        return (Path(self.results) / "continuous" / self.method / self.task / f"seeds{s[0]}-{s[-1]}"
                / config_hash(self.key()))

    def checkpoint(self) -> Path:
        return self.folder() / "checkpoint.pt"

    def weights(self) -> Path:
        """The trained networks alone (``save_weights``; ~12 MB at 2x256 x 5 seeds, not committed)."""
        return self.folder() / "weights.pt"

    def figure_weights(self) -> Path:
        """The networks a figure reads (``FIGURE_MODULES``; ~3-4.5 MB at 2x256 x 5 seeds): committed for the
        runs a canonical figure draws, so that it redraws on a fresh clone."""
        return self.folder() / "figure.pt"

    def cost_networks(self) -> Path:
        """The networks the recovery scores read (``bench.runs.recovery_record.kept_modules``, float16; ~1.4 MB for an
        IDVE run at 2x256 x 5 seeds): committed with the record, so a new recovery metric needs no retraining."""
        return self.folder() / "cost.pt"

    def recovery_history(self) -> Path:
        """The recovery scores of the evaluations so far (``bench.runs.recovery_record``; the record keeps them)."""
        return self.folder() / "recovery.json"

    def timing(self) -> Path:
        """``{"step", "train_wall_s"}`` at the last checkpoint: a resumed run's time so far (``execute``)."""
        return self.folder() / "timing.json"

    def execute(self, on_eval=None) -> dict:
        return execute(self, on_eval)

    def _last_checkpoint(self) -> tuple[int, float] | None:
        """``(step, seconds trained)`` at the checkpoint a resume would start from (``timing.json``), else None."""
        if not self.checkpoint().exists():
            return None
        try:
            timing = read_json(self.timing(), "timing file", 4096)
            return int(timing["step"]), float(timing["train_wall_s"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def progress(self) -> tuple[float, float] | None:
        last = self._last_checkpoint()
        return None if last is None else (min(last[0] / get_profile(self.profile).steps, 1.0), last[1])

    def progress_note(self) -> str:
        last = self._last_checkpoint()
        return "" if last is None else f"step {last[0]} of {get_profile(self.profile).steps} at its last checkpoint"


def degenerate_seeds(history: list[dict], seeds: list[int]) -> list[dict]:
    """The seeds of a run whose actor stopped learning or whose learned constraint forbids the expert, from its
    history alone (``bench.measure.seed_scores``, whose detectors the tables and verdicts read with the rest of the
    record)."""
    return detect_degenerate({"history": history, "seeds": seeds}, learns_cost=False)


def execute(run: ContinuousRun, on_eval=None, trainer=None) -> dict:
    """Train (resuming from the run's checkpoint), evaluate, and return the record; status ``busy`` (saved by
    no one) while another process holds the run's lock, i.e. trains it now. ``trainer(run, on_eval) -> record``:
    another kind of continuous run's training (default: Table 2's, ``_train``)."""
    lock, holder = None, None
    for _ in range(3):
        lock = try_lock(run.folder())
        if lock is not None or (holder := lock_holder(run.folder())) is not None:
            break
        time.sleep(0.2)          # refused, yet no holder: it is letting go (or taking it) this instant
    if lock is None:
        return {"method": run.method, "task": run.task, "status": BUSY, "holder": holder}
    with lock:
        return (trainer or _train)(run, on_eval)


def _train(run: ContinuousRun, on_eval=None) -> dict:
    import torch

    from algorithms.deep.common import OfflineData
    from algorithms.deep.train import train
    from core.runtime import pick_device

    prof = get_profile(run.profile)
    cfg = run.config()
    record = {"method": run.method, "task": run.task, "profile": run.profile, "seeds": run.seeds(),
              "config": cfg.to_dict(), "key_hash": run.key_hash(), "key": run.key(), "code_hash": run.code_hash(),
              "data": data_identity(run.task), "git_commit": git_commit(), "versions": versions(),
              "machine": machine()}
    t0, before = time.perf_counter(), 0.0
    try:
        expert, sub = task_data(run.task)
        if run.force:
            for stale in (run.checkpoint(), run.weights(), run.figure_weights(), run.timing(), run.cost_networks(),
                          run.recovery_history()):
                stale.unlink(missing_ok=True)
        before = _time_before(run)
        tracker = (RecoveryTracker(run, expert, sub, load_agent, run.recovery_history())
                   if scorable_class(run.passport().entry_point()) else None)

        def timed_eval(step, ev):   # after each checkpoint: the time it holds, for a later resume to add on
            atomic_write_text(run.timing(), json.dumps(
                {"step": step, "train_wall_s": before + time.perf_counter() - t0}) + "\n")
            if tracker is not None:
                try:        # a measurement: its failure is said in the record, the training goes on
                    tracker.at_eval(step)
                except Exception as exc:  # noqa: BLE001
                    tracker.errors.append(f"step {step}: {type(exc).__name__}: {exc}"[:300])
            return on_eval(step, ev) if on_eval is not None else False

        device = pick_device()
        data = OfflineData(expert, sub, device)
        if not run.force and discard_damaged_checkpoint(run, cfg, data, device):
            before = 0.0
        if tracker is not None:
            tracker.resume(_checkpoint_step(run))
        with pending_definitions([run.method] if run.pending else []):
            out = train(run.method, cfg, data, env_factory(run.task, prof.eval_max_steps), run.seeds(), prof.steps,
                        prof.eval_every, prof.eval_episodes, checkpoint=run.checkpoint(), device=device,
                        eval_max_steps=prof.eval_max_steps,
                        log=lambda m: cli.stderr_line(f"[{run.task}] {m}"), on_eval=timed_eval)
        record["status"] = out["status"]
        record["history"] = out["history"]
        if out["status"] == "ok":
            record["final"] = out["final"]
            agent = _finished_agent(run)       # read back once for every measurement below
            record.update(_final_diagnostics(agent, expert, sub))
            if tracker is not None:
                record.update(_final_recovery(run, tracker, prof, agent, [h["step"] for h in out["history"]]))
            del agent
        record["degenerate_seeds"] = detect_degenerate(record)    # its final_diagnostics where they were measured
        record["degenerate"] = bool(record["degenerate_seeds"])
        if out["status"] == "ok":
            try:           # the figures' copy of the networks: its failure does not fail a finished run
                save_weights(run)
            except (OSError, RuntimeError, ValueError) as exc:
                cli.stderr_line(f"[{run.task}] [{run.method}] weights.pt not written: {exc}")
        else:
            record["error"] = out["error"]
        record["device"] = str(device)
        del out
        torch.cuda.empty_cache() if torch.cuda.is_available() else None
    except Exception as exc:
        record.update(
            {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        )
    record["wall_s"] = time.perf_counter() - t0
    if record.get("status") == "ok":
        record["train_wall_s"] = before + record["wall_s"]      # every piece of a resumed run
    return record


def _finished_agent(run: ContinuousRun):
    """The trained agent from the finished run's checkpoint, or the error that kept it from loading (each
    measurement below says it, none fails the finished run)."""
    try:
        return load_agent(run)
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        return exc


def _final_diagnostics(agent, expert: dict, sub: dict) -> dict:
    """``{"final_diagnostics": ...}``: the tolerance-based flag shares of a cost-learning method's trained networks
    (``bench.measure.recovery.flag_shares``); empty for other methods, and said (not raised) when they cannot be
    read."""
    from bench.measure.recovery import flag_shares, learns_cost

    try:
        if isinstance(agent, Exception):
            raise agent
        return {"final_diagnostics": flag_shares(agent, expert, sub)} if learns_cost(agent) else {}
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        return {"final_diagnostics_error": f"{type(exc).__name__}: {exc}"}


def _final_recovery(run: ContinuousRun, tracker: RecoveryTracker, prof: Profile, agent, eval_steps: list[int]) -> dict:
    """``{"recovery": ...}`` (``bench.runs.recovery_record``) and ``cost.pt`` beside the record; said (not raised)
    when it cannot be measured: a finished run is not failed by its measurement."""
    run.cost_networks().unlink(missing_ok=True)      # never an older run's beside this record
    try:
        if isinstance(agent, Exception):
            raise agent
        out = tracker.finish(agent, env_factory(run.task, prof.eval_max_steps), prof.eval_max_steps, eval_steps)
        save_cost_networks(agent, run.cost_networks())
        return {"recovery": out}
    except Exception as exc:  # noqa: BLE001  (a finished run is not failed by its measurement)
        return {"recovery_error": f"{type(exc).__name__}: {exc}"[:500]}
