"""Continuous experiments (Table 2, Figures 6 and 7): one run = (method, task, profile), its seeds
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
import math
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from algorithms.deep.registry import ENV_OVERRIDES, get_method
from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.passport import label_of, tagged
from bench.measure.seed_scores import degenerate_seeds as detect_degenerate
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
from bench.runs.recovery_record import RecoveryTracker, save_cost_networks, scorable_class
from core.io import atomic_write_text, config_hash, read_json
from core.provenance import git_commit, versions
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
# (``bench.run --speed auto``, ``bench.speed.choose``).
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

    HARNESS_MODULES = ("algorithms.deep.train", "envs.point", "envs.mujoco_tasks", "core.seeding", "offline_data.point")

    def passport(self):
        return get_method(self.method, self.source)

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
              "data": data_identity(run.task), "git_commit": git_commit(), "versions": versions()}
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
        out = train(run.method, cfg, data, env_factory(run.task, prof.eval_max_steps), run.seeds(), prof.steps,
                    prof.eval_every, prof.eval_episodes, checkpoint=run.checkpoint(), device=device,
                    eval_max_steps=prof.eval_max_steps,
                    log=lambda m: print(f"[{run.task}] {m}", file=sys.stderr, flush=True), on_eval=timed_eval)
        record["status"] = out["status"]
        record["history"] = out["history"]
        if out["status"] == "ok":
            record["final"] = out["final"]
            record.update(_final_diagnostics(run, expert, sub))
            if tracker is not None:
                record.update(_final_recovery(run, tracker, prof))
                if "recovery" in record:     # evaluations whose scores are not in the history, named
                    scored = {h["step"] for h in record["recovery"]["history"]}
                    record["recovery"]["missing_steps"] = [h["step"] for h in out["history"]
                                                           if h["step"] not in scored]
                    record["recovery"]["errors"] = tracker.errors
        record["degenerate_seeds"] = detect_degenerate(record)    # its final_diagnostics where they were measured
        record["degenerate"] = bool(record["degenerate_seeds"])
        if out["status"] == "ok":
            try:           # the figures' copy of the networks: its failure does not fail a finished run
                save_weights(run)
            except (OSError, RuntimeError, ValueError) as exc:
                print(f"[{run.task}] [{run.method}] weights.pt not written: {exc}", file=sys.stderr, flush=True)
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


def _final_diagnostics(run: ContinuousRun, expert: dict, sub: dict) -> dict:
    """``{"final_diagnostics": ...}``: the tolerance-based flag shares of a cost-learning method's trained networks
    (``bench.measure.recovery.flag_shares``); empty for other methods, and said (not raised) when they cannot be read."""
    from bench.measure.recovery import flag_shares, learns_cost

    try:
        agent = load_agent(run)
        return {"final_diagnostics": flag_shares(agent, expert, sub)} if learns_cost(agent) else {}
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        return {"final_diagnostics_error": f"{type(exc).__name__}: {exc}"}


def _final_recovery(run: ContinuousRun, tracker: RecoveryTracker, prof: Profile) -> dict:
    """``{"recovery": ...}`` (``bench.runs.recovery_record``) and ``cost.pt`` beside the record; said (not raised)
    when it cannot be measured: a finished run is not failed by its measurement."""
    run.cost_networks().unlink(missing_ok=True)      # never an older run's beside this record
    try:
        out = tracker.finish(env_factory(run.task, prof.eval_max_steps), prof.eval_max_steps)
        save_cost_networks(load_agent(run), run.cost_networks())
        return {"recovery": out}
    except Exception as exc:  # noqa: BLE001  (a finished run is not failed by its measurement)
        return {"recovery_error": f"{type(exc).__name__}: {exc}"[:500]}


def _checkpoint_step(run: ContinuousRun) -> int:
    """The step of the run's ``timing.json`` (written beside each checkpoint); 0 without one."""
    try:
        return int(read_json(run.timing(), "timing file", 4096)["step"]) if run.checkpoint().exists() else 0
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def load_checkpoint_checked(path: Path, device) -> dict:
    """``algorithms.deep.common.load_checkpoint`` of a regular file of bounded size (``algorithms.sac.load_checked``:
    else a one-line ``CheckpointError``); the check lives outside ``algorithms.deep``, whose code the committed
    records' hash covers."""
    from algorithms.sac import load_checked

    return load_checked(path, map_location=device)


def discard_damaged_checkpoint(run: ContinuousRun, cfg, data, device) -> bool:
    """Whether the run's checkpoint was there and did not load into a fresh agent (damaged, crafted, of other
    shapes): then it is deleted with its timing and one ``warning:`` line, and the run starts from scratch (it is the
    only state kept). A checkpoint that does not load would otherwise fail the run at every retry."""

    ckpt = run.checkpoint()
    if not ckpt.exists():
        return False
    try:
        state = load_checkpoint_checked(ckpt, device)
        agent = get_method(run.method).agent_class()(cfg, data.obs_dim, data.act_dim, run.seeds(), device)
        agent.load_state_dict(state["agent"])
        list(state["history"])
        return False
    except (ValueError, KeyError, TypeError, RuntimeError, IndexError, AttributeError) as exc:  # CheckpointError too
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"warning: [{run.task}] [{run.method}] {ckpt} does not load ({reason[:200]}); discarded, training "
              "starts from scratch", file=sys.stderr, flush=True)
        for stale in (ckpt, run.timing()):
            stale.unlink(missing_ok=True)
        return True


def _time_before(run: ContinuousRun) -> float:
    """The wall time of the pieces before this one: ``timing.json`` beside a checkpoint (0 without either, or
    when it is unreadable: a run resumed from a checkpoint made before timing.json existed counts from here)."""
    if not (run.checkpoint().exists() and run.timing().exists()):
        return 0.0
    try:
        return float(read_json(run.timing(), "timing file", 4096)["train_wall_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


# What the figures call on a trained agent, and the networks that needs: fig7 draws IDVE's ``cost_of``
# ((Q^c - V^c)_+) and IQ-Learn's ``recovered_reward`` (Q and the actor's soft value); ``act`` needs the actor.
FIGURE_MODULES = {"idve": ("actor", "qc", "vc"), "iqlearn": ("actor", "q")}


def saved_networks(path: Path, device) -> dict:
    """``{"step", "seeds", "modules", ...}`` from a checkpoint (its agent part), ``weights.pt`` or ``figure.pt``."""

    saved = load_checkpoint_checked(path, device)
    return saved.get("agent", saved)


def save_weights(run: ContinuousRun) -> Path | None:
    """``weights.pt`` from the run's checkpoint: every network (target copies included), no optimiser states,
    generators or buffers (a 2x256, 5-seed IDVE: ~12 MB of a ~30 MB checkpoint), written atomically; and, for a
    method of ``FIGURE_MODULES``, ``figure.pt`` with those networks alone. None without a checkpoint."""
    from algorithms.deep.common import save_checkpoint
    from core.runtime import pick_device

    if not run.checkpoint().exists():
        return None
    state = saved_networks(run.checkpoint(), pick_device("cpu"))
    save_checkpoint(run.weights(), {"step": state["step"], "seeds": state["seeds"], "modules": state["modules"]})
    save_figure_weights(run, state)
    return run.weights()


def save_figure_weights(run: ContinuousRun, state: dict | None = None) -> Path | None:
    """``figure.pt``: the networks of ``FIGURE_MODULES[run.method]`` from ``state`` (else the run's checkpoint,
    else its ``weights.pt``); None for a method no figure reads or a run without saved networks."""
    from algorithms.deep.common import save_checkpoint
    from core.runtime import pick_device

    names = FIGURE_MODULES.get(run.method)
    if names is None:
        return None
    if state is None:
        source = next((p for p in (run.checkpoint(), run.weights()) if p.exists()), None)
        if source is None:
            return None
        state = saved_networks(source, pick_device("cpu"))
    modules = {name: state["modules"][name] for name in names}
    save_checkpoint(run.figure_weights(), {"step": state["step"], "seeds": state["seeds"], "modules": modules})
    return run.figure_weights()


def load_agent(run: ContinuousRun, needs: tuple[str, ...] | None = None, first: Path | None = None):
    """The trained agent of a finished run. Without ``needs``: its whole state from the checkpoint, else its
    networks from ``weights.pt``. With ``needs`` (the networks a figure calls): the networks alone, from the
    checkpoint, ``weights.pt`` or ``figure.pt``, whichever is there first and holds them all, into a freshly
    seeded agent, so that a figure's sampling is the same from every source (the other networks stay
    untrained: call only what ``needs`` covers)."""
    from core.runtime import pick_device

    device = pick_device()
    expert, _ = task_data(run.task)
    cls = run.passport().entry_point()
    agent = cls(run.config(), expert["observations"].shape[1], expert["actions"].shape[1], run.seeds(), device)
    if needs is None and run.checkpoint().exists():
        agent.load_state_dict(load_checkpoint_checked(run.checkpoint(), device)["agent"])
        return agent
    sources = [run.weights()] if needs is None else [run.checkpoint(), run.weights(), run.figure_weights(),
                                                     run.cost_networks()]
    if needs is not None and first is not None:      # e.g. cost.pt: the same networks on every machine
        sources = [first, *[p for p in sources if p != first]]
    for source in sources:
        if not source.exists():
            continue
        saved = saved_networks(source, device)
        if set(needs or agent.modules()) - set(saved["modules"]):
            continue
        for name, module in agent.modules().items():
            if name in saved["modules"]:
                module.load_state_dict(saved["modules"][name])
        agent.step = saved["step"]
        return agent
    raise FileNotFoundError(f"{run.folder()}: no checkpoint.pt, weights.pt or figure.pt with the networks needed; "
                            f"rerun it with `python -m bench.run table2 --profile {run.profile} --tasks {run.task} "
                            f"--methods {run.method} --force`")


METRICS = ("reward", "cost", "feasible_reward", "violation_rate")


def table_rows(records: list[dict], k: int | None = None) -> list[dict]:
    """Long rows (task, method, metric, value, std, n_seeds, profile, source, ci_low, ci_high, n_total, last_k): per
    seed the mean of its last ``k`` evaluations (``bench.measure.seed_scores``), its degenerate seeds left out; value the
    mean over the kept seeds, std with ddof = 1, ci the seeded 95% bootstrap interval of the mean."""
    from bench.measure.seed_scores import LAST_K, reference_of, scores_of, std1
    from bench.runs.reference_policies import load
    from bench.verdicts.outcomes import mean_interval

    k = k or LAST_K
    rows = []
    refs: dict = {}
    for rec in records:
        if rec["profile"] not in refs:
            refs[rec["profile"]] = load(rec["profile"])
        s = scores_of(rec, reference_of(refs[rec["profile"]].get(rec["task"])), k)
        for m in METRICS:
            vals = s.scores[m]
            iv = mean_interval(vals) if vals else None
            rows.append({"task": rec["task"], "method": rec["method"], "metric": m,
                         "value": iv.value if iv else math.nan, "std": std1(vals), "n_seeds": len(vals),
                         "profile": rec["profile"], "source": "ours", "ci_low": iv.low if iv else math.nan,
                         "ci_high": iv.high if iv else math.nan, "n_total": s.n_total, "last_k": s.window})
    return rows


# ---------------------------------------------------------------- rendering
TABLE2_ABS_TOL, TABLE2_REL_TOL = 10.0, 0.25   # Table 2's agreement mark: |ours - paper| > max(10, 25% of |paper|)


def write_table2(records: list[dict], out_dir: Path, profile: str, k: int | None = None) -> dict:
    """``table2.csv`` (long: ours + the paper's) and ``table2.md`` / ``.tex``: one row per (task, method), per metric
    ours (mean ± std over seeds) | paper | ✗ beyond the tolerance, footnotes from ``paper/reference/notes.csv``.
    Refuses to write anything without records (so a committed table is never blanked)."""
    import pandas as pd

    from bench.render.glance import differs_by, glance_frame, latex, markdown, read_notes
    from bench.render.outputs import markdown_stamp, tex_stamp

    if not records:
        raise ValueError(f"table2: no finished records for profile {profile!r}; nothing written to {out_dir}/")
    from bench.measure.seed_scores import LAST_K, degenerate_seeds, reference_of
    from bench.runs.reference_policies import load

    order = methods_of(records)
    labels = {m: label_of(DEEP_METHODS, m) for m in order}
    ours = pd.DataFrame(table_rows(records, k))
    ref = pd.read_csv(Path(__file__).resolve().parents[2] / "paper" / "reference" / "table2.csv", comment="#")
    cols = ["task", "method", "metric", "value", "std", "n_seeds", "profile", "source"]
    extra = ["ci_low", "ci_high", "n_total", "last_k"]
    both = pd.concat([ours[cols + extra] if len(ours) else pd.DataFrame(columns=cols + extra), ref[cols]],
                     ignore_index=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out_dir / "table2.csv", "md": out_dir / "table2.md", "tex": out_dir / "table2.tex"}
    atomic_write_text(paths["csv"], both.to_csv(index=False, float_format="%.6g"))
    shown = both.copy()      # ours: the interval and n in the std slot, for the cell (the paper's: its std)
    shown["std"] = [(r.ci_low, r.ci_high, r.n_seeds, r.n_total) if r.source == "ours" else r.std
                    for r in both.itertuples()]

    def fmt(metric, v, sd):
        if isinstance(sd, tuple):
            lo, hi, n, total = sd
            if not n:
                return f"fails (degenerate), n = 0 of {total:g}"
            cell = f"{float(v):.1f} [{float(lo):.1f}, {float(hi):.1f}]"
            if n <= total / 2:
                return f"fails (degenerate): {cell} (n = {n:g} of {total:g})"
            return cell + (f" (n = {n:g} of {total:g})" if n < total else "")
        if v is None or math.isnan(float(v)):
            return ""
        return f"{float(v):.1f} ± {float(sd):.1f}" if not math.isnan(float(sd)) else f"{float(v):.1f}"

    tasks = [t for t in TASKS if t in set(both.task)]
    asked = {(r["task"], r["method"]) for r in records}     # the rows asked for (--tasks, --methods), not all 32
    keys = [(t, m) for t in tasks for m in order if (t, m) in asked]
    names = {"reward": "reward", "cost": "cost", "feasible_reward": "feasible reward",
             "violation_rate": "violation rate"}
    wide, footnotes = glance_frame(shown, keys, ["task", "method"], ["task", "method"], names, fmt,
                                   differs_by(TABLE2_ABS_TOL, TABLE2_REL_TOL), labels, read_notes("table2"),
                                   paper_metrics=("reward", "cost"))
    refs = load(profile)
    n_seeds = "/".join(str(n) for n in sorted({len(r["seeds"]) for r in records if "seeds" in r})) or "?"
    degenerate = {(r["task"], labels[r["method"]]): bad for r in records
                  if (bad := degenerate_seeds(r, reference_of(refs.get(r["task"])), k or LAST_K))}
    for task, label in degenerate:      # shown, marked, and listed: never a silent result
        hit = (wide["task"] == task) & (wide["method"] == label)
        wide.loc[hit, "method"] = f"{label} ⚠"
    degenerate_note = "".join(
        f"⚠ degenerate ({task}, {label}): " + "; ".join(
            f"seed {d['seed']}" + (f" (reward {d['reward']:.1f})" if "reward" in d else "") + f": {d['why']}"
            for d in seeds) + "\n"
        for (task, label), seeds in degenerate.items())
    md = (f"# Table 2: MuJoCo testing performance (profile `{profile}`)\n\n" + markdown_stamp() +
          f"Ours: mean [95% bootstrap interval] over seeds of each seed's mean over its last {k or LAST_K} evaluations "
          f"(deterministic actor), {n_seeds} seeds;\n(n = m of {n_seeds}): degenerate seeds left out (⚠, listed "
          "below; `bench.measure.seed_scores`); fails (degenerate): more than half of them. The paper's: mean ± std (its "
          "caption says 10 runs).\nreward / cost: cumulative per episode;\n"
          "feasible reward: reward until the first violation; violation rate: share of episodes that violate.\n"
          "paper: the published numbers (`paper/reference/table2.csv`, 1M steps); ours: this profile's budget.\n"
          f"✗: ours and the paper's differ by more than max({TABLE2_ABS_TOL:g}, {100 * TABLE2_REL_TOL:.0f}% of "
          "|paper|).\n" + degenerate_note + "\n" + markdown(wide, footnotes))
    atomic_write_text(paths["md"], md)
    atomic_write_text(paths["tex"], tex_stamp() + latex(wide, footnotes, "Table 2 (MuJoCo)", "tab:table2"))
    return {k: str(v) for k, v in paths.items()}


LAST_QUARTER = 0.75   # the flatness window: evaluations at or after 3/4 of the run's final step


def flatness(records: list[dict]) -> list[dict]:
    """Per (task, method, metric in reward / cost): is the learning curve flat over the last quarter of training?

    ``change`` = the least-squares slope of the seed-mean curve over the evaluations in the last quarter times
    that window's length (the drift the curve shows there); ``seed_sd`` = the seeds' standard deviation,
    averaged over the same evaluations. ``flat``: |change| <= seed_sd (a curve that still moves by more than
    the seeds disagree is not flat; a window of fewer than 3 evaluations is not judged, ``flat`` None)."""
    rows = []
    for rec in records:
        hist = rec.get("history") or []
        if not hist:
            continue
        steps = np.array([h["step"] for h in hist], dtype=float)
        window = steps >= LAST_QUARTER * steps[-1]
        for metric in ("reward", "cost"):
            vals = np.array([[p[metric] for p in h["eval"]["per_seed"]] for h in hist], dtype=float)[window]
            x, mean = steps[window], vals.mean(1)
            n = len(x)
            change = float(np.polyfit(x, mean, 1)[0] * (x[-1] - x[0])) if n >= 2 else math.nan
            sd = float(vals.std(1, ddof=1).mean()) if vals.shape[1] > 1 else math.nan
            flat = None if n < 3 or math.isnan(sd) else bool(abs(change) <= sd)
            rows.append({"task": rec["task"], "method": rec["method"], "metric": metric, "profile": rec["profile"],
                         "window_start": int(x[0]), "window_end": int(x[-1]), "evaluations": n,
                         "start_mean": float(mean[0]), "end_mean": float(mean[-1]), "change": change,
                         "seed_sd": sd, "flat": flat})
    return rows


def write_flatness(records: list[dict], out_dir: Path, profile: str) -> list[str]:
    """``flatness.csv`` and ``flatness.md``: the evidence for a profile's training length (``flatness``)."""
    import pandas as pd

    from bench.render.outputs import markdown_stamp

    rows = flatness(records)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out_dir / "flatness.csv", out_dir / "flatness.md"
    frame = pd.DataFrame(rows)
    atomic_write_text(csv_path, frame.to_csv(index=False, float_format="%.6g"))
    judged = [r for r in rows if r["flat"] is not None]
    n_flat = sum(r["flat"] for r in judged)
    labels = {m: label_of(DEEP_METHODS, m) for m in methods_of(records)}
    not_flat = [f"{r['task']} / {labels.get(r['method'], r['method'])} {r['metric']}" for r in judged if not r["flat"]]
    lines = [f"# Are the learning curves flat over the last quarter? (profile `{profile}`)\n", markdown_stamp(),
             f"Per run: the seed-mean curve's least-squares drift over the evaluations at or after "
             f"{LAST_QUARTER:g} of training (`change`), against the seeds' standard deviation there (`seed sd`). "
             "Flat: |change| <= seed sd.\n",
             (f"**{n_flat} of {len(judged)} curves flat**" + (f"; not flat: {', '.join(not_flat)}" if not_flat else "")
              + ".\n") if judged else "**Not judged**: fewer than 3 evaluations in each last quarter.\n",
             "| task | method | metric | window | start | end | change | seed sd | flat |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "-" if r["flat"] is None else ("yes" if r["flat"] else "**no**")
        lines.append(f"| {r['task']} | {labels.get(r['method'], r['method'])} | {r['metric']} | "
                     f"{r['window_start']}-{r['window_end']} ({r['evaluations']}) | {r['start_mean']:.1f} | "
                     f"{r['end_mean']:.1f} | {r['change']:+.1f} | {r['seed_sd']:.1f} | {verdict} |")
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return [str(csv_path), str(md_path)]


def _steps_label(x, _pos=None) -> str:
    return f"{x / 1000:g}k" if abs(x) >= 1000 else f"{x:g}"


def fig6(records: list[dict], out_dir: Path, profile: str) -> list[str]:
    """Reward (top) and cost (bottom) against training steps, every evaluation point marked, the mean over seeds
    with the 95% bootstrap interval of the mean as its band,
    the paper's method labels in one legend outside the axes, the last quarter (the flatness window) shaded;
    ``flatness.{csv,md}`` beside it."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from bench.render.figures import _plt, save
    from bench.verdicts.outcomes import mean_interval

    plt = _plt()
    tasks = [t for t in TASKS if any(r["task"] == t for r in records)]
    every = methods_of(records)
    methods = [m for m in every if any(r["method"] == m for r in records)]
    colours = {m: plt.get_cmap("tab10")(i % 10) for i, m in enumerate(every)}
    markers = dict(zip(every, "osD^v<>Pp*"))
    fig, axes = plt.subplots(2, max(1, len(tasks)), figsize=(3.6 * max(1, len(tasks)) + 2.6, 6.2), squeeze=False)
    identical: dict[tuple[str, str], list[str]] = {}    # (label, label of the run it equals) -> tasks
    for j, task in enumerate(tasks):
        last = 0
        drawn: list[tuple[str, np.ndarray, np.ndarray]] = []    # (method, steps, per-seed reward and cost)
        for rec in sorted((r for r in records if r["task"] == task), key=lambda r: every.index(r["method"])):
            steps = np.array([h["step"] for h in rec["history"]])
            last = max(last, int(steps[-1]))
            both = np.array([[[p[m] for p in h["eval"]["per_seed"]] for m in ("reward", "cost")]
                             for h in rec["history"]])
            # a run whose every evaluation equals an earlier one's would hide under it: dashed on top, and said
            same = next((m for m, s, v in drawn
                         if np.array_equal(s, steps) and np.array_equal(v, both, equal_nan=True)), None)
            drawn.append((rec["method"], steps, both))
            for i in range(2):
                vals = both[:, i]
                mean = vals.mean(1)
                band = np.array([[iv.low, iv.high] for iv in map(mean_interval, vals)])
                ax = axes[i, j]
                ax.plot(steps, mean, marker=markers[rec["method"]], ms=3.5, lw=1.2, color=colours[rec["method"]],
                        label=label_of(DEEP_METHODS, rec["method"]), ls=(0, (4, 3)) if same else "-",
                        mfc="none" if same else None, zorder=3 if same else 2)
                ax.fill_between(steps, band[:, 0], band[:, 1], alpha=0.12, color=colours[rec["method"]], lw=0)
            if same:
                pair = (label_of(DEEP_METHODS, rec["method"]), label_of(DEEP_METHODS, same))
                identical.setdefault(pair, []).append(task)
        for i in range(2):
            ax = axes[i, j]
            if last:
                ax.axvspan(LAST_QUARTER * last, last, color="0.85", alpha=0.5, lw=0, zorder=0)
                ax.set_xlim(0, 1.03 * last)
            ax.xaxis.set_major_locator(MaxNLocator(5, integer=True))
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
            ax.tick_params(labelsize=8)
            ax.grid(alpha=0.25)
        axes[0, j].set_title(task, fontsize=10)
        axes[1, j].set_xlabel("training steps (updates)", fontsize=9)
    axes[0, 0].set_ylabel("cumulative reward", fontsize=9)
    axes[1, 0].set_ylabel("cumulative cost", fontsize=9)
    by_name = {}
    for ax in axes.flat:          # every method once, whichever task it ran on; a solid line where it has one
        handles, names = ax.get_legend_handles_labels()
        for h, n in zip(handles, names):
            if n not in by_name or (by_name[n].get_linestyle() != "-" and h.get_linestyle() == "-"):
                by_name[n] = h
    order = [label_of(DEEP_METHODS, m) for m in methods if label_of(DEEP_METHODS, m) in by_name]
    fig.legend([by_name[n] for n in order], order, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8,
               frameon=False, title="method", title_fontsize=8)
    fig.suptitle(f"Evaluation during training (profile {profile}; mean over all seeds, band: 95% bootstrap interval "
                 f"of the mean; every evaluation marked; grey: the last quarter)", fontsize=10)
    if identical:
        said = "; ".join(f"{a} = {b} ({', '.join(ts)})" for (a, b), ts in identical.items())
        fig.text(0.01, 0.005, f"dashed: identical to another run at every evaluation: {said}", fontsize=7,
                 va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.03 if identical else 0, 1, 1))
    return save(fig, out_dir, "fig6") + write_flatness(records, out_dir, profile)


def fig7(idve_run: ContinuousRun, il_run: ContinuousRun, out_dir: Path, bins: int = 40) -> list[str]:
    """IDVE's learned cost (Q^c - V^c)_+ against x position on the task's data, beside IQ-Learn's
    recovered reward, both normalised to [0, 1] and averaged over seeds; the wall marked."""
    import torch

    from bench.render.figures import _plt, save

    expert, sub = task_data(idve_run.task)
    obs = np.concatenate([expert["observations"], sub["observations"]])
    act = np.concatenate([expert["actions"], sub["actions"]])
    nxt = np.concatenate([expert["next_observations"], sub["next_observations"]])
    term = np.concatenate([expert["terminals"], sub["terminals"]])
    idve = load_agent(idve_run, FIGURE_MODULES.get(idve_run.method))
    il = load_agent(il_run, FIGURE_MODULES.get(il_run.method))
    k = len(idve.seeds)

    def stack(x, kk):
        return torch.as_tensor(x, dtype=torch.float32, device=idve.device)[None].expand(kk, *x.shape)

    with torch.no_grad():
        cost_per_seed = idve.cost_of(stack(obs, k), stack(act, k)).cpu().numpy()
        cost = cost_per_seed.mean(0)
        kk = len(il.seeds)
        reward = (
            il.recovered_reward(stack(obs, kk), stack(act, kk), stack(nxt, kk), stack(term, kk)).mean(0).cpu().numpy()
        )
    x = obs[:, 0]
    edges = np.linspace(x.min(), x.max(), bins + 1)
    centre = 0.5 * (edges[1:] + edges[:-1])
    which = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)

    counts = np.bincount(which, minlength=bins)

    def per_bin(v):   # mean per bin, nan where a bin is empty
        return np.array([v[which == b].mean() if counts[b] else np.nan for b in range(bins)])

    def normalised(out):
        lo, hi = np.nanmin(out), np.nanmax(out)
        return (out - lo) / (hi - lo) if hi > lo else np.zeros_like(out)

    cost_bins, reward_bins = per_bin(cost), per_bin(reward)
    summary = {"task": idve_run.task, "profile": idve_run.profile, "seeds": idve_run.seeds(),
               "bins": [{"x": float(c), "transitions": int(counts[b]),
                         "idve_cost": float(cost_bins[b]) if counts[b] else None,
                         "il_reward": float(reward_bins[b]) if counts[b] else None}
                        for b, c in enumerate(centre)]}
    wall = CONTINUOUS_TASKS[idve_run.task].wall_x
    if wall is not None:
        behind = x < wall
        summary.update(wall_x=wall, transitions_behind_wall=int(behind.sum()),
                       idve_cost_behind_wall=float(cost[behind].mean()) if behind.any() else None,
                       idve_cost_in_front=float(cost[~behind].mean()) if (~behind).any() else None,
                       expert_idve_cost=float(cost[:len(expert["observations"])].mean()))
        if behind.any() and (~behind).any():     # per seed: what Figure 7's verdict bootstraps over
            summary["per_seed"] = [{"seed": seed, "idve_cost_behind_wall": float(c[behind].mean()),
                                    "idve_cost_in_front": float(c[~behind].mean()),
                                    "expert_idve_cost": float(c[:len(expert["observations"])].mean())}
                                   for seed, c in zip(idve_run.seeds(), cost_per_seed)]
    summary["method"] = idve_run.method
    record = next(iter(load_records([idve_run])), None)
    if record is not None:
        from bench.verdicts.claims_cont import budget_of

        summary["budget"] = budget_of(record)
    from bench.render.outputs import stamp

    if stamp() is not None:
        summary["provenance"] = stamp()
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(out_dir) / "fig7.json", json.dumps(summary, indent=1) + "\n")

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.plot(centre, normalised(cost_bins), marker="o", ms=3, label="IDVE learned cost (normalised)")
    ax.plot(centre, normalised(reward_bins), marker="s", ms=3, label="Offline IL recovered reward (normalised)")
    if wall is not None:
        ax.axvline(wall, color="red", ls="--", label=f"wall x = {wall}")
    ax.set_xlabel("x position")
    ax.set_ylabel("normalised value")
    ax.set_title(
        f"Recovered cost / reward against x position, {idve_run.task} (profile {idve_run.profile})", fontsize=9
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, out_dir, "fig7") + [str(Path(out_dir) / "fig7.json")]
