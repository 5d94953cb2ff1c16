"""``python -m bench.data``: make, inspect and check the MuJoCo offline datasets; train their experts.

    python -m bench.data make --task NAME|all [--kind expert|suboptimal|all] [--force] [--keep-run]
    python -m bench.data make --task arena|arena-SETTING [--force]    (the point-arena data, datasets/arena)
    python -m bench.data info --task NAME|all [--json]
    python -m bench.data verify [--task NAME|arena|arena-SETTING|all] [--json]    (shipped files against their manifest)
    python -m bench.data ship --task NAME|all [--kind K]        (promote made files into datasets/mujoco)
    python -m bench.data train-expert --task NAME [--steps N] [--seed S]     (resumes from experts/NAME/)
    python -m bench.data eval-expert --task NAME|all [--episodes 10] [--json]
    python -m bench.data export --format minari --task NAME|all [--kind K] [--out DIR] [--data-dir D] [--force]

Progress and ETA go to stderr. Bad input: one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from bench.options import checks as cli
from bench.runs.dataset_files import info_rows, manifest_entry, verify_rows, write_manifest
from envs import MUJOCO_TASKS, mujoco_task


def _tasks(name: str) -> list[str]:
    return list(MUJOCO_TASKS) if name == "all" else [mujoco_task(name).name]


def _kinds(name: str) -> list[str]:
    from offline_data.mujoco import KINDS

    if name == "all":
        return list(KINDS)
    if name not in KINDS:
        raise ValueError(f"unknown kind {name!r}; choose from {', '.join(KINDS)} or all")
    return [name]


def _config(args):
    from bench.runs.datagen import DataConfig

    kw = {}
    for key in ("suboptimal_steps", "expert_trajectories", "episode_steps", "max_expert_attempts"):
        v = getattr(args, key, None)
        if v is not None:
            kw[key] = v
    if getattr(args, "random_steps", None) is not None:
        kw["random_steps"] = args.random_steps
    from bench.options.overrides import apply, parse_set

    cfg = DataConfig(**kw)
    overrides = parse_set(getattr(args, "set", None) or [], ()).layers[0][0]   # unknown fields refused by apply
    return apply("data", cfg, overrides)


def arena_settings(name: str) -> list[str] | None:
    """``--task arena`` (every built-in setting) or ``arena-SETTING``: the point-arena settings; None for any other
    task."""
    from envs import SETTINGS

    if name == "arena":
        return list(SETTINGS)
    if name.startswith("arena-"):
        setting = name.removeprefix("arena-")
        if setting not in SETTINGS:
            raise ValueError(f"unknown task {name!r}: use arena or arena-SETTING with SETTING one of "
                             f"{', '.join(SETTINGS)}")
        return [setting]
    return None


def checked_present(step: str, what: str, check) -> bool:
    """Whether ``check()`` reads what is there without a ``DataError``; says so, or why it is made again."""
    try:
        check()
    except ValueError as exc:        # DataError included
        print(f"[make {step}] {exc}; remaking", file=sys.stderr)
        return False
    print(f"[make {step}] {what} present and checked, skipped (--force remakes it)", file=sys.stderr)
    return True


def cmd_make_arena(args, settings: list[str]) -> int:
    """The point-arena data (``offline_data.arena``): a few seconds a setting; skipped when present and checked."""
    from bench.runs.dataset_files import check_manifest_entries
    from offline_data.arena import KINDS, read_arena_file, write_dataset

    root = Path(args.data_dir) if args.data_dir else None
    for i, setting in enumerate(settings, 1):
        if not args.force and checked_present(f"{i}/{len(settings)}", f"arena-{setting}:", lambda s=setting: [
                check_manifest_entries(s, root), *(read_arena_file(s, kind, root) for kind in KINDS)]):
            continue
        t0 = time.perf_counter()
        entries = write_dataset(setting, root=root)
        sizes = ", ".join(f"{k.split('/')[1]} {e['transitions']} transitions" for k, e in entries.items())
        print(f"[make {i}/{len(settings)}] arena-{setting}: {sizes} in {time.perf_counter() - t0:.1f}s",
              file=sys.stderr)
    return 0


def cmd_make(args) -> int:
    from bench.runs.datagen import make_dataset
    from offline_data.mujoco import DataError, data_path, dataset_path, read_dataset

    settings = arena_settings(args.task)
    if settings is not None:
        return cmd_make_arena(args, settings)
    cfg = _config(args)
    root = Path(args.data_dir) if args.data_dir else None
    jobs = [(t, k) for t in _tasks(args.task) for k in _kinds(args.kind)]
    failed = []
    for i, (task, kind) in enumerate(jobs, 1):
        path = data_path(task, kind, root)
        found = dataset_path(task, kind, root)
        if found.exists() and not args.force and checked_present(
                f"{i}/{len(jobs)}", f"{task}/{kind}: {found}", lambda f=found, t=task, k=kind: read_dataset(f, t, k)):
            continue
        t0 = time.perf_counter()
        try:
            meta = make_dataset(task, kind, root=root, config=cfg, keep_run=args.keep_run)
        except DataError as exc:
            failed.append(f"{task}/{kind}")
            print(f"error: {exc}", file=sys.stderr)
            continue
        print(f"[make {i}/{len(jobs)}] {task}/{kind}: {meta['n_transitions']} transitions -> {path} "
              f"in {time.perf_counter() - t0:.1f}s", file=sys.stderr)
    if failed:
        print(f"error: not made: {', '.join(failed)} (see the lines above)", file=sys.stderr)
        return 1
    return 0


def cmd_info(args) -> int:
    root = Path(args.data_dir) if args.data_dir else None
    rows = info_rows(_tasks(args.task), _kinds(args.kind), root)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            if not r["present"]:
                print(f"{r['task']:<22} {r['kind']:<10} missing ({r['path']})")
            elif not r["checksum_ok"]:
                print(f"{r['task']:<22} {r['kind']:<10} DAMAGED: {r['error']}")
            else:
                print(
                    f"{r['task']:<22} {r['kind']:<10} {r['transitions']:>7} transitions {r['episodes']:>4} episodes "
                    f"({r['episodes_with_violation']} violating)  return {r['return_mean']:.1f} ± {r['return_std']:.1f}"
                    f"  cost {r['cost_mean']:.2f} ± {r['cost_std']:.2f}"
                )
    return 1 if any(r["present"] and not r["checksum_ok"] for r in rows) else 0



def cmd_ship(args) -> int:
    """Promote checked made files into the shipped store (datasets/mujoco) and record them in its manifest.

    Kill-safe: the new file is written beside the old one under a temporary name; the manifest then records the new
    entry with the old one as ``previous``; the file is renamed into place; the manifest drops ``previous``. A kill at
    any point leaves the old pair or the new pair, and ``verify`` accepts either (a cut-off ship: ship again)."""
    from core.io import temp_name
    from offline_data.mujoco import data_path, read_dataset, read_manifest, save_dataset, shipped_dir

    root = Path(args.data_dir) if args.data_dir else None
    entries = read_manifest()
    for task in _tasks(args.task):
        for kind in _kinds(args.kind):
            src = data_path(task, kind, root)
            if not src.exists():
                print(f"error: {src} does not exist; make it first: python -m bench.data make --task {task} "
                      f"--kind {kind}", file=sys.stderr)
                return 2
            ds = read_dataset(src, task, kind)
            dst = data_path(task, kind, shipped_dir())
            name = f"{task}/{kind}"
            if src.resolve() == dst.resolve():   # re-recording a shipped file leaves its bytes alone
                entries[name] = manifest_entry(dst, read_dataset(dst, task, kind))
                write_manifest(entries)
            else:
                staged = temp_name(dst, keep_suffix=True)
                try:
                    save_dataset(staged, ds.arrays, ds.metadata)   # rewritten compressed; same content and checksum
                    new = manifest_entry(staged, read_dataset(staged, task, kind))
                    old = {k: v for k, v in entries.get(name, {}).items() if k != "previous"}
                    entries[name] = {**new, "previous": old} if old and dst.exists() else new
                    write_manifest(entries)      # the new entry, the old one still accepted: the old file verifies
                    os.replace(staged, dst)      # now the new file verifies
                finally:
                    staged.unlink(missing_ok=True)
                entries[name] = new
                write_manifest(entries)
            print(f"[ship] {task}/{kind}: {src} -> {dst} ({dst.stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
    return 0



def cmd_verify(args) -> int:
    from bench.runs.dataset_files import arena_verify_rows
    from envs import SETTINGS

    settings = arena_settings(args.task)
    rows = [] if settings is not None else verify_rows(_tasks(args.task), _kinds(args.kind))
    if settings or args.task == "all":
        rows += arena_verify_rows(settings or SETTINGS, _kinds(args.kind))
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            why = ("ok" if r["ok"] else "missing" if not r["present"] else "not in the manifest" if not r["in_manifest"]
                   else r.get("error") or "checksum differs from the manifest")
            if r.get("note"):
                why += f" ({r['note']})"
            if not r["ok"]:
                why += f"; restore the shipped file with: {r['restore']}"
            print(f"{r['task']:<22} {r['kind']:<10} {why}")
    return 0 if all(r["ok"] for r in rows) else 1


def cmd_train_expert(args) -> int:
    from bench.runs.datagen import train_expert

    out = train_expert(mujoco_task(args.task).name, steps=args.steps, seed=args.seed,
                       out=Path(args.out) if args.out else None, episode_steps=args.episode_steps,
                       checkpoint_every=args.checkpoint_every)
    print(json.dumps(out, indent=1))
    return 0


def cmd_eval_expert(args) -> int:
    from bench.runs.datagen import evaluate_expert

    rows = [evaluate_expert(t, episodes=args.episodes, episode_steps=args.episode_steps) for t in _tasks(args.task)]
    if args.record:
        from offline_data.mujoco import experts_dir

        for r in rows:
            with open(experts_dir() / r["task"] / "evals.jsonl", "a") as f:
                f.write(json.dumps({**r, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}) + "\n")
    print(json.dumps(rows, indent=1) if args.json else "\n".join(
        f"{r['task']:<22} step {r['actor_step']}: return {r['return_mean']:.1f} ± {r['return_std']:.1f}  "
        f"cost {r['cost_mean']:.2f} ± {r['cost_std']:.2f}  violation rate {r['violation_rate']:.0%}" for r in rows))
    return 0


def minari_root(out: str | None) -> Path:
    """Where ``export --format minari`` writes: ``--out``, else where ``minari.load_dataset`` looks
    (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``)."""

    if out:
        return Path(out).expanduser()
    from core.environment import env_folder

    return env_folder("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets")


def cmd_export(args) -> int:
    """The shipped datasets as Minari datasets ``idve-bench/<task>/<kind>-v0`` (``offline_data.minari_export``).
    Every dataset is read and every target checked before anything is written."""
    from offline_data.minari_export import dataset_id, episode_slices, export_minari, require_minari
    from offline_data.mujoco import load_dataset

    require_minari()
    root = minari_root(args.out)
    pairs = [(t, k) for t in _tasks(args.task) for k in _kinds(args.kind)]
    taken = [root / dataset_id(t, k) for t, k in pairs if (root / dataset_id(t, k)).exists()]
    if taken and not args.force:
        raise ValueError(f"{taken[0]} already exists ({len(taken)} of {len(pairs)} targets); pass --force to "
                         "replace them")
    cli.check_output_dir(root, create=False)
    data = [load_dataset(t, k, Path(args.data_dir) if args.data_dir else None) for t, k in pairs]
    for (t, k), ds in zip(pairs, data):
        try:
            episode_slices(ds.arrays)
        except ValueError as exc:
            raise ValueError(f"{dataset_id(t, k)}: {exc}") from None
    for i, ds in enumerate(data, 1):
        t0 = time.perf_counter()
        with cli.writing(root):
            path = export_minari(ds, root, force=args.force)
        print(f"[export] {i}/{len(data)} {dataset_id(ds.metadata['task'], ds.metadata['kind'])}: {len(ds)} "
              f"transitions -> {path} ({time.perf_counter() - t0:.1f}s)", file=sys.stderr)
    print(f"load with: MINARI_DATASETS_PATH={root.resolve()} python -c \"import minari; "
          f"d = minari.load_dataset('{dataset_id(*pairs[0])}')\"", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    names = ", ".join(MUJOCO_TASKS)
    p = cli.OneLineParser(prog="python -m bench.data", description="MuJoCo offline datasets (paper Table 5).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=cli.OneLineParser)

    def common(q, all_ok=True):
        q.add_argument("--task", required=True, help=f"one of {names}" + (" or all" if all_ok else "")
                       + ("; make: also arena or arena-SETTING (the point arena)" if all_ok else ""))
        q.add_argument("--data-dir", default=None, help="data folder (default $IDVE_DATA or .cache/mujoco-data)")
        q.add_argument("--episode-steps", dest="episode_steps", type=cli.positive_int, default=None,
                       help="shorter episodes than the task's own (tiny test budgets only)")

    m = sub.add_parser("make", help="generate datasets (skips present, checked files)")
    common(m)
    m.add_argument("--kind", default="all", help="expert, suboptimal or all")
    m.add_argument("--force", action="store_true", help="regenerate even when present")
    m.add_argument("--suboptimal-steps", dest="suboptimal_steps", type=cli.positive_int, default=None,
                   help="SAC steps of the sub-optimal buffer (default 100000)")
    m.add_argument("--random-steps", dest="random_steps", type=cli.nonneg_int, default=None,
                   help="random-action steps at its start (default 5000)")
    m.add_argument("--expert-trajectories", dest="expert_trajectories", type=cli.positive_int, default=None,
                   help="kept expert trajectories (default 100)")
    m.add_argument("--max-expert-attempts", dest="max_expert_attempts", type=cli.positive_int, default=None,
                   help="expert rollouts tried before giving up (default 1000)")
    m.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any DataConfig field (bench/datagen.py), e.g. --set suboptimal_seed=2 (repeatable)")
    m.add_argument("--keep-run", dest="keep_run", action="store_true",
                   help="keep the SAC run's checkpoint (suboptimal.run/ beside the file) so that a later make with "
                        "more --suboptimal-steps continues it")
    m.set_defaults(fn=cmd_make)

    i = sub.add_parser("info", help="per task and kind: transitions, episodes, violations, return / cost, checksum")
    common(i)
    i.add_argument("--kind", default="all", help="expert, suboptimal or all")
    i.add_argument("--json", action="store_true", help="print the rows as JSON")
    i.set_defaults(fn=cmd_info)

    s = sub.add_parser(
        "ship", help="copy made, checked files into datasets/mujoco (the committed data) and update its manifest"
    )
    common(s)
    s.add_argument("--kind", default="suboptimal", help="expert, suboptimal or all (default suboptimal)")
    s.set_defaults(fn=cmd_ship)

    v = sub.add_parser("verify", help="check every shipped file against its manifest (datasets/mujoco/manifest.json,"
                       " datasets/arena/manifest.json)")
    v.add_argument("--task", default="all", help=f"one of {names}, arena, arena-SETTING or all (default all)")
    v.add_argument("--kind", default="all", help="expert, suboptimal or all")
    v.add_argument("--json", action="store_true", help="print the rows as JSON")
    v.set_defaults(fn=cmd_verify)

    t = sub.add_parser("train-expert", help="train (or resume) the SAC-Lagrangian expert of one task")
    common(t, all_ok=False)
    t.add_argument(
        "--steps",
        type=cli.positive_int,
        default=None,
        help="total env steps (default: the task's ExpertSpec, 110k-150k)",
    )
    t.add_argument("--seed", type=cli.nonneg_int, default=None, help="default 1")
    t.add_argument("--out", default=None, help="checkpoint folder (default experts/TASK)")
    t.add_argument("--checkpoint-every", dest="checkpoint_every", type=cli.positive_int, default=10_000,
                   help="env steps between checkpoints (default 10000)")
    t.set_defaults(fn=cmd_train_expert)

    e = sub.add_parser("eval-expert", help="return / cost of the committed expert (mean action, 10 episodes)")
    common(e)
    e.add_argument("--episodes", type=cli.positive_int, default=10, help="evaluation episodes (default 10)")
    e.add_argument("--json", action="store_true", help="print the rows as JSON")
    e.add_argument("--record", action="store_true", help="append the result to experts/TASK/evals.jsonl")
    e.set_defaults(fn=cmd_eval_expert)

    x = sub.add_parser("export", help="write the shipped datasets in another library's format (Minari)")
    x.add_argument("--format", required=True, choices=["minari"], help="minari: idve-bench/<task>/<kind>-v0")
    x.add_argument("--task", default="all", help=f"one of {names} or all (default all)")
    x.add_argument("--kind", default="all", help="expert, suboptimal or all")
    x.add_argument("--out", default=None,
                   help="datasets root (default $MINARI_DATASETS_PATH, else ~/.minari/datasets: where "
                        "minari.load_dataset looks)")
    x.add_argument("--data-dir", default=None, help="read made files from here instead of the shipped ones")
    x.add_argument("--force", action="store_true", help="replace exports that exist")
    x.set_defaults(fn=cmd_export)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train-expert" and args.task == "all":
        print("error: train-expert takes one task (one training process at a time)", file=sys.stderr)
        return 2
    try:
        return args.fn(args)
    except ValueError as exc:  # DataError included
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return cli.interrupted("what was written is whole (written atomically); the same command resumes")


if __name__ == "__main__":
    cli.exit_with(main)
