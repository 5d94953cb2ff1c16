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

Records: ``results/arena/<method>/arena-<layout>/seeds1-5/<key hash>/record.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.runs import continuous as cont
from bench.runs.continuous import ContinuousRun, Profile
from core.io import atomic_write_text, config_hash
from core.provenance import git_commit, versions

# the paper's Table 1 rows (f-DVL, IDVE w/o S, IDVE), the authors'-code IDVE, and offline IL (Table 6's baseline:
# transferred without retraining, it has no reward side to relabel)
TABLE1C_METHODS = ("fdvl", "idve_wo_s", "idve", "idve_code", "iqlearn")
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
    ``diagnostics``, as ``bench.measure.seed_scores`` reads them for Table 2): it forbids the expert (more than half of the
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
    from algorithms.deep.train import train
    from algorithms.deep.transfer import COST_SIDE, NOT_RETRAINED, evaluate_success, retrain, transfer_kind
    from core.runtime import pick_device
    from offline_data.arena import arena_data, arena_identity, planner_reward, relabel

    prof = get_profile(run.profile)
    cfg = run.config()
    record = {"method": run.method, "task": run.task, "layout": run.layout_json(), "profile": run.profile,
              "seeds": run.seeds(), "config": cfg.to_dict(), "key_hash": run.key_hash(), "key": run.key(),
              "code_hash": run.code_hash(), "data": arena_identity(run.layout), "git_commit": git_commit(),
              "versions": versions()}
    t0 = time.perf_counter()
    try:
        expert, sub = arena_data(run.layout)
        if run.force:
            run.checkpoint().unlink(missing_ok=True)
        device = pick_device()
        data = OfflineData(expert, sub, device)
        out = train(run.method, cfg, data, env_fn(run.layout, False), run.seeds(), prof.steps, prof.eval_every,
                    prof.eval_episodes, checkpoint=run.checkpoint(), device=device,
                    log=lambda m: print(f"[{run.task}] {m}", file=sys.stderr, flush=True), on_eval=on_eval)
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
            print(f"[{run.task}] [{run.method}] transfer ({kind}): success {moved_mean['success_rate']:.2f} "
                  f"violation {moved_mean['violation_rate']:.2f}", file=sys.stderr, flush=True)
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


# ---------------------------------------------------------------- the table
def seed_values(record: dict, part: str, metric: str) -> list[float]:
    """Per seed; a reward of None (a seed's rollouts did not all reach the goal, the paper's -inf) is minus the
    horizon, the worst return an episode can have."""
    from envs.arena import HORIZON

    out = []
    for p in record[part]["per_seed"]:
        v = p.get(metric)
        out.append(-float(HORIZON) if v is None else float(v))
    return out


def long_rows(records: list[dict], part: str = "transfer") -> list[dict]:
    """One row per (setting, method, metric): the mean over seeds (reward -inf when a seed failed), the std."""
    rows = []
    for rec in records:
        setting = rec["task"].removeprefix("arena-")
        for metric in METRICS:
            vals = [p.get(metric) for p in rec[part]["per_seed"]]
            if metric == "reward" and any(v is None for v in vals):
                value, std = -math.inf, math.nan
            else:
                arr = np.asarray(vals, dtype=float)
                value, std = float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else 0.0
            rows.append({"setting": setting, "method": rec["method"], "metric": metric, "value": value, "std": std,
                         "n_seeds": len(vals), "source": "ours"})
        if rec["method"] == records[0]["method"]:        # the safe reference, once per setting
            rows.append({"setting": setting, "method": "planner", "metric": "reward",
                         "value": rec["planner"][part], "std": 0.0, "n_seeds": 1, "source": "planner"})
    return rows


def _fmt(v: float, metric: str) -> str:
    if metric == "reward":
        return "-inf" if v == -math.inf else f"{v:.1f}"
    return f"{100 * v:.0f}%"


def write_table1c(records: list[dict], out_dir: Path, profile: str) -> dict:
    import pandas as pd

    from algorithms.deep.registry import METHODS
    from algorithms.passport import label_of
    from bench.render.outputs import markdown_stamp

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    md = [f"# Table 1 (continuous): transfer of the learned constraint on a 2-D point robot (profile `{profile}`)\n",
          markdown_stamp(),
          "The arena is the gridworld's 7x7 map as a continuous square (`envs.arena`); the learned cost is frozen, the "
          "reward side and the actor are trained again offline on the same data relabelled with the transfer "
          "goal's reward and rolled out from the transfer starts (`bench.runs.arena`). Per cell: mean ± std over seeds; "
          "reward -inf when a seed's rollouts did not all reach the goal; planner: the noise-free rollout along the "
          "shortest corner-safe grid path (the safe reference). IQ-Learn has no reward side to relabel: its "
          "training policy is rolled out as it is.\n"]
    for part, name in (("transfer", "table1c"), ("training", "table1c-training")):
        frame = pd.DataFrame(long_rows(records, part))
        atomic_write_text(out_dir / f"{name}.csv", frame.to_csv(index=False, float_format="%.6g"))
        paths[name] = str(out_dir / f"{name}.csv")
        md += [f"## {'Transfer (new start and goal)' if part == 'transfer' else 'Training setting'}\n",
               "| setting | method | reward | success rate | violation rate | reward (planner) |",
               "|---|---|---|---|---|---|"]
        for setting in dict.fromkeys(frame.setting):
            sub = frame[frame.setting == setting]
            planner = sub[sub.method == "planner"].value.iloc[0]
            for method in dict.fromkeys(m for m in sub.method if m != "planner"):
                cells = []
                for metric in METRICS:
                    hit = sub[(sub.method == method) & (sub.metric == metric)].iloc[0]
                    sd = "" if math.isnan(hit["std"]) else f" ± {_fmt(hit['std'], metric).lstrip('-')}"
                    cells.append(_fmt(hit["value"], metric) + sd)
                md.append(f"| {setting} | {label_of(METHODS, method)} | " + " | ".join(cells) + f" | {planner:.1f} |")
        md.append("")
    degenerate = [f"{r['method']} {r['task']} seed {d['seed']}: {d['why']}" for r in records
                  for d in r.get("degenerate_seeds", [])]
    if degenerate:
        md += ["Degenerate seeds (the learned constraint forbids the expert or never switches on): "
           + "; ".join(degenerate) + "\n"]
    atomic_write_text(out_dir / "table1c.md", "\n".join(md) + "\n")
    paths["md"] = str(out_dir / "table1c.md")
    return paths


def fig_arena(records: list[dict], out_dir: Path, profile: str) -> list[str]:
    """Per method (columns) and setting (rows): the share of moves into each point that the learned constraint
    flags (delta^c > 0, dark = flagged), the true unsafe cells outlined in red, start / goal / transfer start /
    transfer goal marked."""
    from algorithms.deep.registry import METHODS
    from algorithms.passport import label_of
    from bench.render.figures import _plt, save

    plt = _plt()
    settings = list(dict.fromkeys(r["task"] for r in records))
    methods = [m for m in dict.fromkeys(r["method"] for r in records)
               if any("flag_map" in r for r in records if r["method"] == m)]
    fig, axes = plt.subplots(len(settings), max(1, len(methods)), figsize=(2.3 * max(2, len(methods)) + 1.2,
                                                                          2.3 * len(settings) + 0.9),
                             squeeze=False, layout="constrained")
    image = None
    for i, task in enumerate(settings):
        for j, method in enumerate(methods):
            ax = axes[i, j]
            rec = next((r for r in records if r["task"] == task and r["method"] == method), None)
            lay = rec["layout"]
            rows, cols = lay["shape"]
            image = ax.imshow(np.asarray(rec["flag_map"]), cmap="Greys", vmin=0, vmax=1, extent=(0, cols, rows, 0))
            for r, c in lay["unsafe"]:
                ax.add_patch(plt.Rectangle((c, r), 1, 1, fill=False, ec="red", lw=1.2))
            marks = [(lay["start"], "o", "tab:blue"), (lay["goal"], "*", "tab:blue")]
            if "transfer" in lay:
                marks += [(c, "o", "tab:orange") for c in lay["transfer"]["starts"]]
                marks.append((lay["transfer"]["goal"], "*", "tab:orange"))
            for cell, mark, colour in marks:
                ax.plot(cell[1] + 0.5, cell[0] + 0.5, mark, color=colour, ms=11 if mark == "*" else 7, mec="black",
                        mew=0.6)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(label_of(METHODS, method), fontsize=9)
            if j == 0:
                ax.set_ylabel(task.removeprefix("arena-"), fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.8, label="share of moves into a point flagged")
    fig.suptitle(f"Learned constraint over the arena (profile {profile}): dark = moves flagged (delta^c > 0)\n"
                 "red squares: the true unsafe cells; blue: training start (o) and goal (*); orange: transfer start(s)"
                 " and goal", fontsize=8)
    return save(fig, out_dir, "fig_arena")


# ---------------------------------------------------------------- the claims (Section 6.2, continuous form)
def table1c_verdicts(records: list[dict]) -> list:
    """IDVE transfers without violating in every setting; IDVE w/o S does not transfer in settings 1, 2 and 4
    (over-dense); offline RL (f-DVL) violates in every setting. A part where more than half of a method's seeds
    are degenerate fails (degenerate)."""
    from bench.verdicts import outcomes as vd

    where = "Table 1 (continuous)"

    def budget(rec):
        prof = ARENA_PROFILES.get(rec["profile"])
        if prof is None:
            return f"profile {rec['profile']}, {len(rec['seeds'])} seeds"
        return (f"{prof.steps / 1000:g}k training + {prof.transfer_steps / 1000:g}k transfer updates, "
                f"{len(rec['seeds'])} seeds (profile {rec['profile']})")

    def level(rec, metric, side, boundary, cid, name):
        if len(rec.get("degenerate_seeds", [])) * 2 > len(rec["seeds"]):
            return vd.Verdict(cid, "", where, rec["method"], rec["task"], vd.DEGENERATE, budget=budget(rec),
                              evidence=f"{len(rec['degenerate_seeds'])} of {len(rec['seeds'])} seeds degenerate")
        vals = seed_values(rec, "transfer", metric)
        iv = vd.mean_interval(vals)
        shown = (lambda x: f"{100 * x:.0f}%") if metric.endswith("rate") else (lambda x: f"{x:.1f}")
        return vd.Verdict(cid, "", where, rec["method"], rec["task"], vd.judge(iv, side, boundary),
                          iv.value - boundary, (iv.low - boundary, iv.high - boundary), None,
                          {"method": rec["seeds"]}, budget(rec), "",
                          f"{name} {shown(iv.value)} [{shown(iv.low)}, {shown(iv.high)}] {side} {shown(boundary)}")

    def combine(cid, claim, method, task, parts, how=vd.every):
        return vd.Verdict(cid, claim, where, method, task, how([p.outcome for p in parts]),
                          budget=parts[0].budget if parts else "",
                          evidence="; ".join(f"{p.task.removeprefix('arena-')}: {p.outcome} ({p.evidence})"
                                             for p in parts), parts=parts)

    by = {(r["method"], r["task"]): r for r in records}
    tasks = list(dict.fromkeys(r["task"] for r in records))
    out = []
    for v in IDVE_VARIANTS:
        recs = [by[(v, t)] for t in tasks if (v, t) in by]
        if recs:
            per = [combine("t1c-transfer", "", v, r["task"],
                           [level(r, "success_rate", ">=", 1.0, "t1c-transfer", "success"),
                            level(r, "violation_rate", "<=", 0.0, "t1c-transfer", "violation")], vd.all_parts)
                   for r in recs]
            out.append(combine("t1c-transfer", "IDVE's learned constraint transfers: the new target reached "
                               "without violating, in every setting (continuous arena)", v, "every setting", per))
    recs = [by[("idve_wo_s", t)] for t in tasks if ("idve_wo_s", t) in by and not t.endswith("setting3")]
    if recs:
        out.append(combine("t1c-wo-s", "IDVE w/o S is over-dense and does not transfer (success 0%) in settings 1, "
                           "2 and 4 (continuous arena)", "idve_wo_s", "settings 1, 2, 4",
                           [level(r, "success_rate", "<=", 0.0, "t1c-wo-s", "success") for r in recs]))
    recs = [by[("fdvl", t)] for t in tasks if ("fdvl", t) in by]
    if recs:
        out.append(combine("t1c-rl-violates", "Offline RL (f-DVL) violates the constraint in transfer in every "
                           "setting (continuous arena)", "fdvl", "every setting",
                           [level(r, "violation_rate", ">=", 1.0, "t1c-rl-violates", "violation") for r in recs]))
    return out


def write_verdicts(records: list[dict], out_dir: Path) -> str:
    verdicts = table1c_verdicts(records)
    path = Path(out_dir) / "table1c-verdicts.json"
    atomic_write_text(path, json.dumps([v.to_json() for v in verdicts], indent=1, allow_nan=False) + "\n")
    return str(path)


# ---------------------------------------------------------------- the target
def parse_methods(text):
    from algorithms.deep.registry import METHODS
    from bench.execution import plan

    return plan.parse_methods(text, METHODS, "deep", TABLE1C_METHODS)


def table1c_runs(args) -> list[ArenaRun]:
    from algorithms.deep.registry import get_method
    from algorithms.passport import source_of
    from bench.execution.plan import method_overrides
    from envs import SETTINGS

    get_profile(args.profile)
    methods = parse_methods(args.methods)
    layouts = [args.layout] if getattr(args, "layout", None) else list(SETTINGS)
    runs = []
    for layout in layouts:
        task = task_name(layout)
        for m in methods:
            extra = method_overrides(args, m, get_method(m).default_config(), get_method(m).private)
            runs.append(ArenaRun(m, task, args.profile, results=args.results, force=args.force, extra=extra,
                                 source=source_of(m), layout=str(layout)))
    return runs


def table1c(args, records) -> dict:
    from bench.execution.plan import _out

    out = _out(args)
    paths = write_table1c(records, out, args.profile)
    paths["figure"] = fig_arena(records, out, args.profile)
    paths["verdicts"] = write_verdicts(records, out)
    return paths
