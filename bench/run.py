"""``python -m bench.run TARGET``: regenerate a table or figure of the paper, beside its numbers.

Each target (``bench.targets.registry``) declares its grid of runs (methods x layouts x expert fractions x configs x
seeds), runs what is not yet recorded under ``results/`` (joblib, 2 workers), and renders from the records
into ``paper/``. This module is the command line only.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from algorithms.deep.registry import METHODS as DEEP_METHODS
from algorithms.tabular.registry import METHODS as GRID_METHODS
from bench.execution.sweep import BACKENDS, BackendError, dask_client
from bench.measure.seed_scores import LAST_K
from bench.options import checks as cli
from bench.options import overrides as config_mod
from bench.options.checks import UsageError
from bench.options.run_options import RunOptions
from bench.records.run_shape import describe_run, in_progress, measured_run_time, time_left
from bench.render import outputs
from bench.render.snapshot import snapshot_markdown
from bench.runs import continuous as cont
from bench.targets.registry import TARGETS, check_seeds_given, run_target, status, target_lines, targets_markdown
from envs.gridworld import LayoutError


def method_names() -> tuple:
    return tuple(dict.fromkeys([*GRID_METHODS, *DEEP_METHODS]))


def resolve_overrides(args) -> config_mod.Overrides:
    """``--config FILE``, then ``--set``, then ``--lam`` / ``--alpha`` (later ones win)."""
    names = method_names()
    ov = config_mod.load_file(args.config, names) if args.config else config_mod.Overrides()
    ov = ov.then(config_mod.parse_set(args.set, names))
    quick = {k: v for k, v in (("lam", args.lam), ("alpha", args.alpha)) if v is not None}
    return ov.then(config_mod.Overrides(quick))


def parse_options(argv) -> RunOptions:
    """``argv`` parsed and its overrides resolved, as the targets take them (for scripts and tests; no checks of
    ``main``'s, which a command line gets)."""
    args = build_parser().parse_args(argv)
    return RunOptions.from_args(args, resolve_overrides(args))


def build_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<10} {what} [{expected}]" for name, what, expected in target_lines())
    p = cli.OneLineParser(
        prog="python -m bench.run", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Regenerate the paper's tables and figures beside its numbers.",
        epilog=f"targets (expected wall time on a 2-core machine, after set-up):\n{lines}")
    p.add_argument("target", nargs="?", choices=list(TARGETS) + ["status"], metavar="TARGET",
                   help="one of the targets below, or `status TARGET`")
    p.add_argument("--list-targets", action="store_true", help="print the targets (name, what, expected time) and "
                   "exit; with --markdown as the README's table")
    p.add_argument("--markdown", action="store_true", help="with --list-targets: a Markdown table; with status "
                   "table2: the done records' reward / cost as a task x method Markdown table")
    p.add_argument("what", nargs="?", help=argparse.SUPPRESS)
    p.add_argument("--seeds", type=cli.seed_count, default=None,     # None: not given (RunOptions' default, 5)
                   help="seeds 1..N (default 5, Table 4); table2, fig6, fig7, table1c: their --profile fixes the seeds")
    p.add_argument("--jobs", type=cli.worker_count, default=2, help="joblib workers (default 2, one thread each)")
    p.add_argument("--force", action="store_true", help="rerun runs that are already recorded")
    p.add_argument("--results", default="results", help="results store (default results/)")
    p.add_argument("--out", default=None, help="where tables and figures go (default: paper/ for the canonical "
                   "runs, else RESULTS/outputs/<profile-or-gridworld>-<hash>/; see bench.render.outputs.is_canonical)")
    p.add_argument("--lam", type=cli.lam, default=None, help="override lambda (0, 1) of IDVE and f-DVL")
    p.add_argument("--alpha", type=cli.alpha, default=None, help="override IDVE's sparsity alpha (a number or -inf)")
    p.add_argument("--fractions", type=lambda s: [cli.fraction(x) for x in s.split(",")], default=None,
                   help="fig8/fig9: comma-separated expert fractions (default 0.1,0.2,...,1.0)")
    p.add_argument("--config", help="JSON file of config overrides: {\"lam\": 0.45} for every method that has the "
                   "field, {\"idve\": {\"alpha\": -1}} for one method, or a bench.tune best-parameter file")
    p.add_argument("--set", action="append", default=[], metavar="[METHOD.]FIELD=VALUE",
                   help="override any config field (repeatable), e.g. --set lam=0.45 --set idve.hidden=[64,64]; "
                        "VALUE is JSON or a bare string")
    p.add_argument("--rerun-stale", action="store_true",
                   help="also rerun done runs whose record was made by other code (see status's 'stale')")
    p.add_argument("--backend", choices=BACKENDS, default="joblib", help="joblib (local, default) or dask")
    p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT (with --backend dask)")
    m = p.add_argument_group("MuJoCo targets (table2, table5, fig6, fig7)")
    m.add_argument("--profile", default=outputs.COMMITTED_PROFILE,
                   help="; ".join(f"{k}: {v.expected}" for k, v in cont.PROFILES.items()))
    m.add_argument("--last-k", type=cli.positive_int, default=LAST_K,
                   help="report / table2 / fig6: a seed's score is the mean of its last K evaluations (default 5; 1: "
                        "the last evaluation alone)")
    m.add_argument("--pending", action="store_true",
                   help="the methods' pending definitions (algorithms.deep.registry.PENDING: a rerun under way, "
                        "table2 and table1c); never writes paper/")
    m.add_argument("--tasks", help=f"comma-separated, from {','.join(cont.TASKS)} (default: the four MuJoCo tasks)")
    m.add_argument("--speed", choices=("auto", "off"), default="auto",
                   help="auto (default): the execution settings measured fastest on this machine (fused Adam or "
                        "not; cached in RESULTS/speed/ by python -m bench.speed; not part of the run keys); off: "
                        "the configs' defaults")
    g = p.add_argument_group("gridworld target")
    g.add_argument("--layout", help="layout JSON file (or setting1..setting4)")
    g.add_argument("--methods", default=None, help=f"comma-separated: gridworld from {','.join(GRID_METHODS)}; "
                   f"table2 / fig6 from {','.join(DEEP_METHODS)}; or MODULE:ATTR, a method passport from outside "
                   "the package (docs/extending.md) (default: the target's own)")
    g.add_argument("--expert-fraction", type=cli.fraction, default=1.0, help="share of expert transitions kept, (0, 1]")
    g.add_argument("--json", nargs="?", const="-", help="gridworld: also write the JSON to this file; "
                   "report: also write every verdict as JSON to this file; status: print the counts as JSON")
    r = p.add_argument_group("results target")
    r.add_argument("--csv", help="results: write every record (runs/, continuous/ and arena/ under --results) as one "
                                 "tidy CSV table to this file")
    r.add_argument("--parquet", help="results: the same table as Parquet (needs pyarrow)")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list_targets:
        print(targets_markdown() if args.markdown else parser.epilog, end="" if args.markdown else "\n")
        return 0
    if args.target is None:
        parser.error("the following arguments are required: TARGET (or --list-targets)")
    t0 = time.perf_counter()
    try:
        if args.what and args.target != "status":
            raise UsageError(f"unexpected argument {args.what!r} after target {args.target!r}")
        if args.seeds is not None:
            check_seeds_given(args.what if args.target == "status" else args.target, args.profile)
        opts = RunOptions.from_args(args, resolve_overrides(args))     # past here, options are this one object
        if args.scheduler and args.backend != "dask":
            raise UsageError("--scheduler is only used with --backend dask")
        if args.backend == "dask" and args.target != "status":
            with dask_client(args.scheduler):   # reachable? (one-line error before anything runs)
                pass
        if args.target == "status":
            counts, runs = status(opts)
            if args.markdown:
                if not runs or not all(isinstance(r, cont.ContinuousRun) for r in runs):
                    raise UsageError(f"status --markdown: {args.what!r} has no MuJoCo runs; it is for table2, fig6 "
                                     "and fig7")
                print(snapshot_markdown(runs), end="")
            elif args.json:
                print(json.dumps(counts))
            else:
                print("  ".join(f"{k} {v}" for k, v in counts.items()))
                seconds, partial = measured_run_time(runs)
                note = (f" ({partial} records made before per-piece timing: a resumed one counts its last piece only)"
                        if partial else "")
                print(f"measured run time of the done runs: {seconds / 3600:.2f} h, one worker each{note}")
                left = time_left(runs)
                if left and left[1]:
                    jobs = max(args.jobs, 1)
                    print(f"time left (estimated): {left[0] / 3600:.1f} h of one-worker time for {left[1]} runs "
                          f"(each at its method's mean time over the done runs, else all done runs' mean, less what a "
                          f"resumable one has done), about {max(left[0] / jobs, left[2]) / 3600:.1f} h with --jobs "
                          f"{jobs}")
                for run, pid in in_progress(runs):
                    print(f"in progress (pid {pid or '?'}): {describe_run(run)}")
            return 0
        if args.target == "gridworld" and args.json == "-":
            raise UsageError("gridworld: --json needs a file name")
        if args.out is not None:
            cli.check_output_dir(args.out, create=False)    # unwritable: one line, before any run; creates nothing
        if args.target == "gridworld" and args.json:
            cli.check_output_dir(Path(args.json).parent, create=False)
        result = run_target(args.target, opts)
    except (UsageError, LayoutError, BackendError, config_mod.ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        raise                   # the reader of stdout went away: cli.exit_with ends quietly
    except OSError as exc:
        print(f"error: cannot write {exc.filename or outputs.current_dir() or args.out}: {cli.os_reason(exc)}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return cli.interrupted()
    finally:
        outputs.end()
    wall = time.perf_counter() - t0
    if args.target != "gridworld" and result:
        print(json.dumps(result, indent=1, default=str))
    print(f"{args.target}: wall time {wall:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    cli.exit_with(main)
