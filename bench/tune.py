"""``python -m bench.tune TARGET --n-trials N [--methods M,...]``: optuna search over a method's hyperparameters
(IDVE: lambda and alpha), on validation seeds.

No method is tuned on the seeds that are reported: trials run seeds 101, 102, ... (``VALIDATION_SEED``), the
tables seeds 1, 2, .... ``--methods a,b,c`` tunes each method in turn with the same ``--n-trials`` (equal budgets:
one study per method, ``METHOD-TARGET``), over the space ``SEARCH_SPACES`` gives it.

TARGET is a grid-world setting (``setting1`` ... ``setting4``), a layout JSON file or a continuous task. The
grid-world objective is the transfer success without violation (the share of transfer rollouts that reach
the new goal and never enter an unsafe cell), averaged over seeds; a layout without a transfer
block uses the training setting. Each seed's result is reported to a median pruner as an
intermediate value. Runs go through the same results store as ``bench.run``, so a tuned
configuration that ``bench.run --config`` later asks for is already recorded.

Storage: a SQLite file under ``results/`` by default (no server); several processes or machines
share one study through the same SQLite file on a shared disk, an optuna journal file
(``--storage journal:PATH``) or an RDB URL (``postgresql://...``). ``--resume`` continues a study.
The best parameters are written as a config file that ``python -m bench.run --config FILE``
accepts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from bench.execution.study_storage import BUSY_POLL_S, WORKER, TuneError, fail_dead_trials, open_storage
from bench.options import checks as cli
from bench.records.store import Store, atomic_write_text
from bench.runs.gridworld import GridRun, execute, needs_run, save_record
from envs.gridworld import SETTINGS, LayoutError, get_layout

LAM_RANGE = (0.3, 0.9)
ALPHA_RANGE = (-10.0, 2.0)
CONT_LAM_RANGE = (0.5, 0.95)
CONT_ALPHA_RANGE = (-20.0, 0.0)
VALIDATION_SEED = 101        # trials use seeds 101..100+K; the reported runs 1..K
# per method: (field, low, high) searched by optuna; the IDVE family shares lambda and alpha
_IDVE_SPACE = (("lam", *CONT_LAM_RANGE), ("alpha", *CONT_ALPHA_RANGE))
SEARCH_SPACES = {
    "continuous": {"idve": _IDVE_SPACE, "idve_floor": _IDVE_SPACE, "idve_wo_s": (("lam", *CONT_LAM_RANGE),),
                   "idve_wo_a": _IDVE_SPACE, "idve_code": (("lam", *CONT_LAM_RANGE), ("awr_temperature", 1.0, 20.0)),
                   "fdvl": (("lam", *CONT_LAM_RANGE), ("awr_temperature", 1.0, 20.0)),
                   "fdvl_chi2": (("lam", *CONT_LAM_RANGE),), "iqlearn": (("alpha", 0.05, 5.0),)},
    "gridworld": {"idve": (("lam", *LAM_RANGE), ("alpha", *ALPHA_RANGE)),
                  "idve_code": (("lam", *LAM_RANGE), ("alpha", *ALPHA_RANGE)),
                  "idve_gap": (("lam", *LAM_RANGE), ("alpha", *ALPHA_RANGE)),
                  "idve_wo_a": (("lam", *LAM_RANGE), ("alpha", *ALPHA_RANGE)),
                  "idve_wo_s": (("lam", *LAM_RANGE),), "fdvl": (("lam", *LAM_RANGE),)},
}
# a tuned IDVE's values serve its ablations too (the paper's Table 2 gives them IDVE's settings)
SHARED_WITH = {"idve": ["idve", "idve_wo_s", "idve_wo_a"]}
def build_parser():
    p = cli.OneLineParser(prog="python -m bench.tune", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", help="setting1..setting4, a layout JSON file, or a continuous task "
                   "(blocked-halfcheetah, ..., point-wall)")
    p.add_argument("--n-trials", type=cli.positive_int, required=True,
                   help="trials run by this process, per method")
    p.add_argument("--methods", default="idve", help="comma-separated methods tuned in turn, each with --n-trials "
                   "trials (default idve)")
    p.add_argument("--jobs", type=cli.worker_count, default=1, help="trials in parallel threads of this process")
    p.add_argument("--storage", help="optuna storage URL (default sqlite:///RESULTS/optuna.db; journal:PATH for a "
                                     "journal file)")
    p.add_argument("--study", type=cli.safe_name, help="study name (default METHOD-TARGET; A-Z a-z 0-9 . _ -; one "
                   "method only)")
    p.add_argument("--resume", action="store_true", help="continue the study if it exists")
    p.add_argument("--seeds", type=cli.seed_count, default=5,
                   help="grid world: validation seeds 101..100+K per trial (default 5)")
    p.add_argument("--expert-fraction", type=cli.fraction, default=1.0, help="share of expert transitions kept")
    p.add_argument("--sampler-seed", type=int, default=None, help="seed of the TPE sampler (default: random)")
    p.add_argument("--results", default="results", help="results store (default results/)")
    p.add_argument("--out", help="best-parameter config file (default RESULTS/tune/STUDY.best.json)")
    p.add_argument("--profile", default="quick", help="continuous tasks: training budget (paper, quick, toy, smoke)")
    p.add_argument("--plot", metavar="DIR", help="also write optuna's matplotlib plots of the study into DIR "
                   "(optimisation history, parameter importances, lambda x alpha contour; png)")
    p.add_argument("--max-violation", type=float, default=0.1,
                   help="continuous tasks: feasibility constraint on the violation rate (default 0.1)")
    return p


def resolve_target(target: str):
    from bench.runs.continuous import TASKS

    if "\0" in target:
        raise TuneError(f"target {target!r}: a NUL byte is not allowed in a name or path")
    if target not in SETTINGS and target not in TASKS and not target.endswith(".json") and not Path(target).exists():
        raise TuneError(f"unknown target {target!r}: use one of {', '.join(SETTINGS)}, a layout .json file, or a "
                        f"continuous task ({', '.join(TASKS)})")
    layout = get_layout(target)
    layout_json = "" if target in SETTINGS else json.dumps(layout.to_json())
    return layout, layout_json


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        methods = check_methods(args)
        for method in methods:
            rc = tune(args, method)
            if rc:
                return rc
        return 0
    except (TuneError, LayoutError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return cli.interrupted("the finished trials are kept in the study; --resume continues it")
    except BrokenPipeError:
        raise
    except OSError as exc:     # a full disk or a store that went away mid-study: trials so far are kept
        print(f"error: cannot write {exc.filename or args.results}: {cli.os_reason(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001  (the storage's driver errors: sqlite "database or disk is full", ...)
        if not type(exc).__module__.startswith(("sqlalchemy", "optuna", "sqlite3")):
            raise
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"error: optuna storage: {reason[:300]}", file=sys.stderr)
        return 2


def check_methods(args) -> list[str]:
    """The methods of ``--methods``, each with a search space for the target's half (before anything runs)."""
    from bench.runs.continuous import TASKS

    half = "continuous" if args.target in TASKS else "gridworld"
    methods = [m.strip() for m in str(args.methods).split(",") if m.strip()]
    bad = [m for m in methods if m not in SEARCH_SPACES[half]]
    if not methods or bad:
        raise TuneError(f"--methods {args.methods!r}: {half} methods with a search space are "
                        f"{', '.join(SEARCH_SPACES[half])}")
    if args.study and len(methods) > 1:
        raise TuneError("--study names one study: give it with one method only")
    return methods


def tune(args, method: str = "idve") -> int:
    import optuna

    from bench.runs import continuous as cont
    from core.runtime import limit_threads

    limit_threads(1)
    continuous = args.target in cont.TASKS
    if continuous:
        cont.get_profile(args.profile)
        if not 0.0 <= args.max_violation <= 1.0:
            raise TuneError(f"--max-violation {args.max_violation!r} is outside [0, 1]")
        layout, layout_json, target_name = None, "", args.target
    else:
        layout, layout_json = resolve_target(args.target)
        target_name = layout.name
    half = "continuous" if continuous else "gridworld"
    space = SEARCH_SPACES[half][method]
    study_name = cli.check_name(args.study or f"{method}-{target_name}", "study name")
    for what, value in (("--results", args.results), ("--out", args.out), ("--storage", args.storage),
                        ("--plot", args.plot)):
        if value and "\0" in value:
            raise TuneError(f"{what} {value!r}: a NUL byte is not allowed in a path")
    # where the results go, checked before any trial runs (creates nothing)
    best_file = Path(args.out) if args.out else Path(args.results) / "tune" / f"{study_name}.best.json"
    if best_file.is_dir():
        raise TuneError(f"--out {str(best_file)!r} is a folder; give a file name")
    cli.check_output_dir(best_file.parent, create=False)
    if args.plot:
        cli.check_output_dir(args.plot, create=False)
    storage_url = args.storage or f"sqlite:///{Path(args.results).resolve()}/optuna.db"
    storage = open_storage(storage_url)
    optuna.logging.set_verbosity(optuna.logging.ERROR)   # a failed trial: our one line, not its traceback
    exists = study_name in {s.study_name for s in optuna.study.get_all_study_summaries(storage)}
    if exists and not args.resume:
        raise TuneError(f"study {study_name!r} already exists in {storage_url}: pass --resume to continue it "
                        f"or --study NAME for a new one")
    # continuous tasks: maximise the feasible reward with the violation rate as a constraint
    # (optuna's constrained TPE: a trial is feasible when its "constraint" attribute is <= 0)
    constraints = (lambda t: t.user_attrs.get("constraint", [1.0])) if continuous else None
    study = optuna.create_study(
        study_name=study_name,
        storage=storage,
        direction="maximize",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=args.sampler_seed, constraints_func=constraints),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=1),
    )
    fail_dead_trials(study)
    part = None if continuous else ("transfer" if layout.has_transfer else "train")
    seeds = list(range(VALIDATION_SEED, VALIDATION_SEED + args.seeds))
    t0 = time.perf_counter()

    def suggest(trial) -> dict:
        return {name: trial.suggest_float(name, lo, hi) for name, lo, hi in space}
    finished = 0

    def continuous_objective(trial):
        trial.set_user_attr("worker", WORKER)
        overrides = suggest(trial)
        run = cont.ContinuousRun(method, args.target, args.profile, results=args.results,
                                 extra=tuple(sorted(overrides.items())), first_seed=VALIDATION_SEED)

        def on_eval(step, ev):
            trial.report(ev["mean"]["feasible_reward"], step)
            return trial.should_prune()

        if cont.needs_run(run):
            rec = cont.execute(run, on_eval=on_eval)
            # another tuning worker trains this very trial (same sampler seed): wait for its record
            while rec["status"] == cont.BUSY and cont.run_state(run) != "done":
                time.sleep(BUSY_POLL_S)
                rec = cont.execute(run, on_eval=on_eval)
            if rec["status"] != cont.BUSY:
                cont.save_record(run, rec)
        rec = Store(args.results).load(run.path()) or {"error": f"{run.path()} is missing or unreadable"}
        if rec.get("status") != "ok":
            raise optuna.TrialPruned(rec.get("error", "run failed"))
        final = rec["final"]["mean"]
        trial.set_user_attr("constraint", [final["violation_rate"] - args.max_violation])
        trial.set_user_attr("violation_rate", final["violation_rate"])
        return final["feasible_reward"]

    def objective(trial):
        trial.set_user_attr("worker", WORKER)
        overrides = suggest(trial)
        scores = []
        for step, seed in enumerate(seeds):
            run = GridRun(method, args.target, args.expert_fraction, seed, tuple(sorted(overrides.items())),
                          results=args.results, layout_json=layout_json)
            if needs_run(run):
                save_record(run, execute(run))
            rec = Store(args.results).load(run.path()) or {"error": f"{run.path()} is missing or unreadable"}
            if rec.get("status") != "ok":
                raise optuna.TrialPruned(f"run failed: {rec.get('error')}")
            scores.append(rec["metrics"][part]["safe_success_rate"])
            trial.report(sum(scores) / len(scores), step)
            if trial.should_prune():
                raise optuna.TrialPruned()
        return sum(scores) / len(scores)

    def progress(study, trial):
        nonlocal finished
        finished += 1
        elapsed = time.perf_counter() - t0
        eta = elapsed / finished * (args.n_trials - finished)
        try:
            best = f"{study.best_value:.3f}"
        except ValueError:
            best = "n/a"
        value = f"{trial.value:.3f}" if trial.value is not None else trial.state.name.lower()
        print(f"[tune {study_name}] trials {finished}/{args.n_trials}  value {value}  best {best}  "
              f"elapsed {elapsed:5.1f}s  ETA {eta:5.1f}s", file=sys.stderr, flush=True)

    study.optimize(continuous_objective if continuous else objective, n_trials=args.n_trials, n_jobs=args.jobs,
                   callbacks=[progress])
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        print(f"[tune {study_name}] no trial completed (all pruned or failed)", file=sys.stderr)
        return 0
    values = {round(t.value, 12) for t in done}
    if len(done) > 1 and len(values) == 1:
        print(f"[tune {study_name}] warning: every one of the {len(done)} completed trials scored {done[0].value:.3f}: "
              "the objective does not separate these parameters here (e.g. it saturates at this expert fraction; "
              "try --expert-fraction 0.1 or 0.5)", file=sys.stderr)
    if args.plot:
        for path in plot_study(study, Path(args.plot)):
            print(f"[tune {study_name}] plot {path}", file=sys.stderr)
    if continuous:   # the best feasible trial (violation rate within the limit), else the best one
        feasible = [t for t in done if t.user_attrs.get("constraint", [1.0])[0] <= 0]
        best = max(feasible or done, key=lambda t: t.value)
    else:
        best = study.best_trial
    out = best_file
    objective_name = (f"feasible reward, violation rate <= {args.max_violation} ({args.profile} profile)"
                      if continuous else f"{part} safe success")
    payload = {"study": study_name, "storage": storage_url, "target": args.target, "objective": objective_name,
               "best_value": best.value, "n_trials": len(done), "expert_fraction": args.expert_fraction,
               "method": method, "validation_seeds": (cont.ContinuousRun(method, args.target, args.profile,
                                                                         first_seed=VALIDATION_SEED).seeds()
                                                        if continuous else seeds),
               "feasible": (best.user_attrs.get("constraint", [1.0])[0] <= 0) if continuous else None,
               "methods": SHARED_WITH.get(method, [method]), "overrides": best.params}
    atomic_write_text(out, json.dumps(payload, indent=1) + "\n")
    print(json.dumps(payload, indent=1))
    example = (f"table2 --profile {args.profile} --tasks {args.target}" if continuous
               else "table1" if args.target in SETTINGS else f"gridworld --layout {args.target}")
    print(f"best parameters written to {out}; use: python -m bench.run {example} --config {out}", file=sys.stderr)
    return 0


def plot_study(study, out_dir: Path) -> list[str]:
    """optuna's matplotlib plots of ``study``: history, parameter importances (when two or more parameters
    vary over two or more completed trials), lambda x alpha contour. One png each; returns their paths."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    plots = {"history": lambda: ovm.plot_optimization_history(study),
             "importances": lambda: ovm.plot_param_importances(study),
             "contour_lam_alpha": lambda: ovm.plot_contour(study, params=["lam", "alpha"])}
    for name, make in plots.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # optuna marks its matplotlib backend experimental
            try:
                ax = make()
            except (ValueError, RuntimeError, ZeroDivisionError) as exc:   # too few trials for this plot
                print(f"[tune] {name} plot skipped: {exc}", file=sys.stderr)
                continue
        fig = (ax.flat[0] if hasattr(ax, "flat") else ax).figure
        fig.tight_layout()
        path = out_dir / f"{study.study_name}_{name}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(str(path))
    return written


if __name__ == "__main__":
    cli.exit_with(main)
