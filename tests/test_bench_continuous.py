"""Smoke runs of the MuJoCo bench targets on the toy task (the MuJoCo tasks need their data)."""

import json
from pathlib import Path

import pandas as pd
import pytest

from algorithms.deep.registry import METHODS as DEEP_METHODS
from bench.render import mujoco_figures
from bench.run import main


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    base = tmp_path_factory.mktemp("cont")
    args = ["--profile", "smoke", "--tasks", "point-wall", "--results", str(base / "res"), "--out", str(base / "out")]
    assert main(["table2", *args]) == 0
    return base, args


def test_table2_long_format_beside_the_paper(smoke):
    base, _ = smoke
    df = pd.read_csv(base / "out" / "table2.csv")
    assert list(df.columns) == ["task", "method", "metric", "value", "std", "n_seeds", "profile", "source",
                                "ci_low", "ci_high", "n_total", "last_k"]
    ours = df[df.source == "ours"]
    kept = ours[ours.n_seeds > 0]     # a method degenerate on its one seed has no score (NaN), shown as such
    assert (kept.ci_low <= kept.value).all() and (kept.value <= kept.ci_high).all() and set(ours.n_total) == {1}
    assert ours[ours.n_seeds == 0].value.isna().all()
    # every registered method (the paper's five, the authors' code, our variant, the f-DVL control)
    assert set(ours.method) == set(DEEP_METHODS) >= {"idve", "idve_code", "idve_floor", "idve_wo_s", "idve_wo_a",
                                                     "fdvl", "fdvl_chi2", "iqlearn"}
    assert set(ours.metric) == {"reward", "cost", "feasible_reward", "violation_rate"}
    assert set(ours.profile) == {"smoke"} and set(ours.task) == {"point-wall"}
    paper = df[df.source == "paper"]
    assert len(paper) == 40 and set(paper.metric) == {"reward", "cost"}
    md = (base / "out" / "table2.md").read_text()
    assert "| task " in md and "cost paper" in md and "| point-wall " in md
    assert "| blocked-halfcheetah " not in md      # only the rows asked for (issue 33)


def test_records_carry_curves_and_rerun_skips(smoke, capsys):
    base, args = smoke
    recs = list((base / "res").glob("continuous/*/point-wall/seeds1-1/*/record.json"))
    assert len(recs) == len(DEEP_METHODS)
    rec = json.loads(recs[0].read_text())
    assert rec["status"] == "ok" and [h["step"] for h in rec["history"]] == [20, 40]
    assert {"config", "seeds", "git_commit", "versions", "machine", "key_hash"} <= set(rec)
    capsys.readouterr()
    assert main(["fig6", *args]) == 0
    n = len(DEEP_METHODS)
    assert f"{n} of {n} runs already recorded, skipped" in capsys.readouterr().err
    assert (base / "out" / "fig6.png").stat().st_size > 10_000


def test_fig7_and_status(smoke, capsys):
    base, args = smoke
    assert main(["fig7", *args]) == 0
    assert (base / "out" / "fig7.png").stat().st_size > 10_000
    summary = json.loads((base / "out" / "fig7.json").read_text())
    assert summary["wall_x"] == -0.5 and summary["task"] == "point-wall"
    assert sum(b["transitions"] for b in summary["bins"]) > summary["transitions_behind_wall"] > 0
    # the bins and the wall split are two views of one set of costs: their transition-weighted means agree
    bins = [b for b in summary["bins"] if b["transitions"]]
    total = sum(b["transitions"] for b in bins)
    n_behind = summary["transitions_behind_wall"]
    by_bins = sum(b["idve_cost"] * b["transitions"] for b in bins) / total
    by_wall = (summary["idve_cost_behind_wall"] * n_behind + summary["idve_cost_in_front"] * (total - n_behind)) / total
    assert by_bins == pytest.approx(by_wall, rel=1e-4, abs=1e-9)
    capsys.readouterr()
    assert main(["status", "table2", *args, "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {
        "total": len(DEEP_METHODS),
        "done": len(DEEP_METHODS),
        "missing": 0,
        "failed": 0,
        "corrupt": 0,
        "stale": 0,
    }


@pytest.mark.parametrize("args, needle", [
    (["table2", "--profile", "huge"], "unknown profile 'huge'"),
    (["table2", "--tasks", "blocked-cheetah"], "unknown task 'blocked-cheetah'"),
])
def test_bad_input(args, needle, capsys, tmp_path):
    assert main([*args, "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "o").exists() and not (tmp_path / "r").exists()


def test_report_judges_the_mujoco_claims_from_table2_records(smoke):
    base, args = smoke
    # the gridworld's Adam variants (idve, idve_code, ablations) on a short schedule
    short = ["--set", "reward_warmup_steps=2000", "--set", "cost_steps=1000", "--set", "reward_steps=500"]
    assert main(["report", "--seeds", "1", "--fractions", "1.0", *args, *short]) == 0
    text = (base / "out" / "README.md").read_text()
    row = [line for line in text.splitlines() if "below offline RL" in line][0]
    # judged from the records, unless a run is degenerate (40 smoke updates leave the cost side untrained): then
    # it is left out of the verdicts and the report says which
    degenerate = [line for line in text.splitlines() if line.startswith("Left out of the verdicts as degenerate")]
    if degenerate:
        assert "point-wall/" in degenerate[0]
    else:
        assert "not run" not in row and "point-wall" in row


def test_table2_marks_a_degenerate_seed_leaves_it_out_and_lists_why(tmp_path):
    from bench.render.table2 import write_table2

    def record(method, dead_seed2):
        per_seed = [{"reward": 10.0 + 10 * i, "cost": 1.0, "feasible_reward": 5.0, "violation_rate": 0.5}
                    for i in range(2)]
        diag = {"actor_weight_mass": [1.0, 0.0 if dead_seed2 else 1.0]}
        hist = [{"step": s, "eval": {"per_seed": per_seed}, "diagnostics": diag} for s in (10, 20)]
        return {"task": "point-wall", "method": method, "profile": "smoke", "seeds": [1, 2], "history": hist,
                "config": {}, "final": {"per_seed": per_seed}}

    paths = write_table2([record("idve", True), record("fdvl", False)], tmp_path, "smoke")
    md = (tmp_path / "table2.md").read_text()
    assert "IDVE ⚠" in md and "Offline RL (f-DVL) ⚠" not in md
    assert "⚠ degenerate (point-wall, IDVE): seed 2 (reward 20.0): actor-weight mass 0 < 0.001" in md
    assert "10.0 [10.0, 10.0] (n = 1 of 2)" in md            # seed 2 (reward 20) left out, n shown
    df = pd.read_csv(paths["csv"])
    fdvl = df[(df.method == "fdvl") & (df.metric == "reward") & (df.source == "ours")].iloc[0]
    assert fdvl.value == 15.0 and fdvl["std"] == pytest.approx(50 ** 0.5)       # ddof = 1
    caption = (tmp_path / "table2.tex").read_text().split("\\caption{")[1].split("}\n")[0]
    assert "last 5 evaluations" in caption and "2 seeds" in caption and "10 runs" in caption    # issue 28 item 1


def test_a_finished_run_leaves_weights_that_give_the_trained_agent_without_its_checkpoint(smoke):
    import torch

    from bench.runs import continuous as cont

    base, _ = smoke
    run = cont.ContinuousRun("idve", "point-wall", "smoke", results=str(base / "res"))
    assert run.weights().exists() and run.weights().stat().st_size < run.checkpoint().stat().st_size
    from offline_data import task_data

    expert, _ = task_data("point-wall")
    obs = torch.as_tensor(expert["observations"][:12], dtype=torch.float32)[None]
    act = torch.as_tensor(expert["actions"][:12], dtype=torch.float32)[None]
    trained = cont.load_agent(run)
    from_checkpoint, acts = trained.cost_of(obs, act), trained.act(obs)
    moved = run.checkpoint().rename(run.checkpoint().with_suffix(".away"))
    gone = run.weights().with_suffix(".gone")
    try:
        agent = cont.load_agent(run)
        assert torch.equal(agent.cost_of(obs, act), from_checkpoint) and agent.step == 40
        assert torch.equal(agent.act(obs), acts)
        run.weights().rename(gone)
        with pytest.raises(FileNotFoundError, match="--tasks point-wall --methods idve --force"):
            cont.load_agent(run)
    finally:
        moved.rename(run.checkpoint())
        if gone.exists():
            gone.rename(run.weights())


def test_fig7_redraws_the_same_from_the_committed_figure_weights_alone(smoke, tmp_path):
    from bench.runs import continuous as cont

    base, args = smoke
    runs = [cont.ContinuousRun(m, "point-wall", "smoke", results=str(base / "res")) for m in ("idve", "iqlearn")]
    for run in runs:
        assert run.figure_weights().stat().st_size < run.weights().stat().st_size
    assert not cont.ContinuousRun("fdvl", "point-wall", "smoke", results=str(base / "res")).figure_weights().exists()
    out_all, out_fig = tmp_path / "all", tmp_path / "fig"
    mujoco_figures.fig7(*runs, out_all)
    hidden = [(p, p.with_suffix(".hidden")) for run in runs for p in (run.checkpoint(), run.weights())]
    try:
        for p, h in hidden:
            p.rename(h)
        mujoco_figures.fig7(*runs, out_fig)
        with pytest.raises(FileNotFoundError):      # the whole agent is not in figure.pt
            cont.load_agent(runs[0])
    finally:
        for p, h in hidden:
            h.rename(p)
    bins = [json.loads((d / "fig7.json").read_text())["bins"] for d in (out_all, out_fig)]
    assert bins[0] == bins[1] and any(b["idve_cost"] for b in bins[0] if b["transitions"])


def test_a_resumed_run_adds_the_time_of_its_earlier_pieces(smoke):
    from bench.runs import continuous as cont

    base, _ = smoke
    run = cont.ContinuousRun("fdvl", "point-wall", "smoke", results=str(base / "res"))
    rec = json.loads(run.path().read_text())
    assert rec["train_wall_s"] == rec["wall_s"]           # one piece
    timing = json.loads(run.timing().read_text())
    assert timing["step"] == 40 and 0 < timing["train_wall_s"] <= rec["wall_s"]
    saved = run.timing().read_text()
    try:      # as if killed after its last checkpoint, with 1000 s behind it: the resume adds them
        run.timing().write_text(json.dumps({"step": 40, "train_wall_s": 1000.0}))
        again = cont.execute(run)
        assert again["status"] == "ok" and 1000.0 < again["train_wall_s"] < 1000.0 + again["wall_s"] + 1e-6
    finally:
        run.timing().write_text(saved)


def test_fig6_names_every_method_once_even_one_missing_on_the_first_task(tmp_path):

    def rec(task, method):
        hist = [{"step": s, "eval": {"per_seed": [{"reward": 1.0, "cost": 0.0}] * 2}} for s in (10, 20)]
        return {"task": task, "method": method, "profile": "smoke", "history": hist}

    records = [rec("blocked-halfcheetah", "fdvl"), rec("blocked-walker", "fdvl"), rec("blocked-walker", "idve")]
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    captured = {}
    real_legend = plt.Figure.legend

    def spy(self, handles, labels, **kw):
        captured["labels"] = list(labels)
        return real_legend(self, handles, labels, **kw)

    plt.Figure.legend = spy
    try:
        paths = mujoco_figures.fig6(records, tmp_path, "smoke")
    finally:
        plt.Figure.legend = real_legend
    assert captured["labels"] == [DEEP_METHODS["idve"].label, DEEP_METHODS["fdvl"].label]
    assert (tmp_path / "flatness.md").read_text().count("**Not judged**") == 1 and str(tmp_path / "fig6.png") in paths


def test_fig6_draws_a_run_identical_to_another_dashed_and_says_so(tmp_path, monkeypatch):
    """Two methods with the same evaluations (w/o A and f-DVL chi2: nothing flagged) would draw one on the other."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from bench.runs import continuous as cont

    def rec(method, reward):
        seeds = lambda s: [{"reward": reward + s, "cost": 1.0}, {"reward": reward, "cost": 0.0}]  # noqa: E731
        hist = [{"step": s, "eval": {"per_seed": seeds(s)}} for s in (10, 20, 30)]
        return {"task": "blocked-walker", "method": method, "profile": "smoke", "history": hist}

    captured = {}
    real_savefig = plt.Figure.savefig

    def spy(self, *a, **kw):
        walker = next(ax for ax in self.axes if ax.get_title() == "blocked-walker")     # its reward axes
        captured["styles"] = {line.get_label(): line.get_linestyle() for line in walker.get_lines()}
        captured["texts"] = [t.get_text() for t in self.texts]
        captured["legend"] = {t.get_text(): h.get_linestyle()
                              for t, h in zip(self.legends[0].get_texts(), self.legends[0].legend_handles)}
        return real_savefig(self, *a, **kw)

    monkeypatch.setattr(plt.Figure, "savefig", spy)
    other = rec("idve_wo_a", 6.0)             # on a second task w/o A differs: its legend line is the solid one
    other["task"] = "blocked-halfcheetah"
    mujoco_figures.fig6([rec("fdvl_chi2", 5.0), rec("idve_wo_a", 5.0), rec("fdvl", 7.0), other,
               {**rec("fdvl_chi2", 5.0), "task": "blocked-halfcheetah"}], tmp_path, "smoke")
    label = {m: DEEP_METHODS[m].label for m in ("fdvl_chi2", "idve_wo_a", "fdvl")}
    dup = "idve_wo_a" if cont.CONT_METHODS.index("idve_wo_a") > cont.CONT_METHODS.index("fdvl_chi2") else "fdvl_chi2"
    orig = "fdvl_chi2" if dup == "idve_wo_a" else "idve_wo_a"
    assert captured["styles"][label[dup]] == "--" and captured["styles"][label[orig]] == "-"
    assert captured["styles"][label["fdvl"]] == "-"
    assert any(f"{label[dup]} = {label[orig]} (blocked-walker)" in t for t in captured["texts"])
    assert captured["legend"][label[dup]] == "-"


def test_a_run_another_process_trains_is_skipped_not_trained_twice(tmp_path, capsys):
    """A second process (a figure started beside a sweep) must not train a run the first holds: it writes no
    record or checkpoint there, says who holds it, and `status` lists it as in progress; once the holder is gone,
    the run trains."""
    import subprocess
    import sys

    from bench.runs import continuous as cont

    res, out = tmp_path / "res", tmp_path / "out"
    run = cont.ContinuousRun("fdvl", "point-wall", "smoke", results=str(res))
    args = ["--profile", "smoke", "--tasks", "point-wall", "--methods", "fdvl",
            "--results", str(res), "--out", str(out)]
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from bench.records.run_shape import try_lock; h = try_lock(sys.argv[1]); "
         "print('held' if h else 'not', flush=True); sys.stdin.read()", str(run.folder())],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parent.parent)
    try:
        assert holder.stdout.readline().strip() == "held"
        capsys.readouterr()
        assert main(["table2", *args]) != 0
        err = capsys.readouterr().err
        assert f"another process (pid {holder.pid}) is running it now" in err
        assert not run.path().exists() and not run.checkpoint().exists()
        assert main(["status", "table2", *args]) == 0
        assert f"in progress (pid {holder.pid}): fdvl point-wall" in capsys.readouterr().out
    finally:
        holder.communicate("")
    assert main(["table2", *args]) == 0
    assert json.loads(run.path().read_text())["status"] == "ok"
    assert main(["status", "table2", *args]) == 0
    assert "in progress" not in capsys.readouterr().out


def test_status_markdown_shows_each_done_record_and_what_is_missing(smoke, capsys):
    base, args = smoke
    capsys.readouterr()
    assert main(["status", "table2", *args, "--markdown"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("8 of 8 runs done (smoke profile, seeds 1-1)")
    row = next(line for line in out.splitlines() if line.startswith("| point-wall |"))
    fdvl = json.loads(next((base / "res" / "continuous" / "fdvl").rglob("record.json")).read_text())
    header = next(line for line in out.splitlines() if line.startswith("| task |"))
    cells = dict(zip(header.strip("|").split(" | "), row.strip("|").split(" | ")))
    reward, cost = (float(v) for v in cells["`fdvl`"].split(" ⚠")[0].split(" / "))
    assert reward == pytest.approx(fdvl["final"]["mean"]["reward"], abs=0.5)
    assert cost == pytest.approx(fdvl["final"]["mean"]["cost"], abs=0.05)
    missing = ["--profile", "smoke", "--tasks", "point-wall", "--results", str(base / "empty")]
    assert main(["status", "table2", *missing, "--markdown"]) == 0
    assert capsys.readouterr().out.startswith("0 of 8 runs done")
    assert main(["status", "table1", "--markdown"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no MuJoCo runs" in err[0]


def test_time_left_is_each_missing_run_at_its_methods_measured_time_less_what_it_has_done(smoke, tmp_path):
    import shutil

    from bench.records.run_shape import time_left
    from bench.runs import continuous as cont

    base, _ = smoke
    res = str(tmp_path / "res")          # a copy of two done records: the shared smoke results stay as they are
    done = {m: cont.ContinuousRun(m, "point-wall", "smoke", results=res) for m in ("fdvl", "idve")}
    for m, run in done.items():
        run.folder().mkdir(parents=True)
        shutil.copy(cont.ContinuousRun(m, "point-wall", "smoke", results=str(base / "res")).path(), run.path())
    seconds = {m: json.loads(r.path().read_text())["train_wall_s"] for m, r in done.items()}
    half = cont.ContinuousRun("fdvl", "point-wall", "smoke", results=res, extra=(("lam", 0.5),))
    fresh = cont.ContinuousRun("idve", "point-wall", "smoke", results=res, extra=(("lam", 0.5),))
    half.folder().mkdir(parents=True)
    half.checkpoint().write_bytes(b"")          # only its presence is read here
    half.timing().write_text(json.dumps({"step": 10, "train_wall_s": 3.0}))     # 10 of the smoke profile's 40
    assert half.progress() == (0.25, 3.0) and "step 10 of 40" in half.progress_note()
    left, n, longest = time_left([*done.values(), half, fresh])
    assert n == 2 and left == pytest.approx(0.75 * seconds["fdvl"] + seconds["idve"])
    assert longest == pytest.approx(max(0.75 * seconds["fdvl"], seconds["idve"]))
    assert time_left([half, fresh]) is None
    forced = cont.ContinuousRun("fdvl", "point-wall", "smoke", results=res, extra=(("lam", 0.5),), force=True)
    assert time_left([*done.values()], [forced])[0] == pytest.approx(seconds["fdvl"])   # starts over


# ---------------------------------------------------------------- constraint recovery in the records (issue 30)
def test_a_cost_learner_record_has_recovery_at_every_evaluation_and_keeps_its_cost_networks(smoke):
    import torch

    from bench.measure import recovery as rc
    from bench.runs import continuous as cont
    from offline_data import task_data

    base, _ = smoke
    run = cont.ContinuousRun("idve_code", "point-wall", "smoke", results=str(base / "res"))
    record = json.loads((run.folder() / "record.json").read_text())
    r = record["recovery"]
    assert [h["step"] for h in r["history"]] == [h["step"] for h in record["history"]] == [20, 40]
    assert r["scorer"].startswith("Q^c") and r["kept_modules"] == ["qc", "vc"]
    assert r["labels"]["in_sample"]["unsafe"] > 0 and r["labels"]["heldout"]["transitions"] > 0
    assert r["history"][-1]["in_sample"] == r["final"]["in_sample"]
    # cost.pt: float16, weights only, and the same scores as the full trained agent within float16's rounding
    saved = torch.load(run.cost_networks(), weights_only=True)
    assert saved["dtype"] == "float16" and set(saved["modules"]) == {"qc", "vc"}
    assert all(v.dtype == torch.float16 for m in saved["modules"].values() for v in m.values())
    expert, sub = task_data("point-wall")
    data = rc.in_sample(expert, sub, "point-wall")
    full = rc.recovery(cont.load_agent(run), data)
    hidden = [(p, p.with_suffix(".hidden")) for p in (run.checkpoint(), run.weights())]
    try:
        for p, h in hidden:
            p.rename(h)
        kept = rc.recovery(cont.load_agent(run, ("qc", "vc")), data)
    finally:
        for p, h in hidden:
            h.rename(p)
    for a, b in zip(full, kept):
        assert a["auc_qc"] == pytest.approx(b["auc_qc"], abs=0.02) and a["auc_dc"] == pytest.approx(b["auc_dc"],
                                                                                                       abs=0.02)
    assert r["final"]["in_sample"][0]["auc_qc"] == pytest.approx(full[0]["auc_qc"], abs=1e-6)


def test_iqlearn_is_scored_by_its_negated_recovered_reward_and_fdvl_not_at_all(smoke):
    import torch

    from bench.measure import recovery as rc
    from bench.runs import continuous as cont
    from offline_data import task_data

    base, _ = smoke
    run = cont.ContinuousRun("iqlearn", "point-wall", "smoke", results=str(base / "res"))
    agent = cont.load_agent(run)
    expert, sub = task_data("point-wall")
    data = rc.in_sample(expert, sub, "point-wall")
    from algorithms.deep.common import seed_generators

    b = rc._stacked(agent, data)
    before = [g.get_state() for g in agent.batch_gens]
    got = rc.recovery(agent, data)[0]
    assert all(torch.equal(g.get_state(), s) for g, s in zip(agent.batch_gens, before))   # training draws untouched
    agent.batch_gens = seed_generators(agent.seeds, "recovery-soft-value")
    with torch.no_grad():
        r_hat = agent.recovered_reward(b["observations"], b["actions"], b["next_observations"], b["terminals"])
    by_hand = rc.roc_auc(-r_hat[0].numpy(), data["unsafe"])
    assert got["auc_qc"] == pytest.approx(by_hand) and got["flag_precision"] is None
    assert rc.recovery(agent, data)[0] == got                                            # the same numbers again
    assert json.loads((run.folder() / "record.json").read_text())["recovery"]["scorer"].startswith("-r_hat")
    fdvl = cont.ContinuousRun("fdvl", "point-wall", "smoke", results=str(base / "res"))
    assert "recovery" not in json.loads((fdvl.folder() / "record.json").read_text())
    assert not fdvl.cost_networks().exists()


def test_recovery_csv_is_written_beside_table2_in_long_format(smoke):
    base, _ = smoke
    df = pd.read_csv(base / "out" / "recovery.csv")
    assert {"task", "method", "metric", "sample", "value", "ci_low", "ci_high", "n_seeds"} <= set(df.columns)
    assert set(df.metric) == {"auc_qc", "ap_qc", "auc_dc", "ap_dc", "flag_precision", "flag_recall"}
    assert {"idve", "idve_code", "iqlearn"} <= set(df.method) and "fdvl" not in set(df.method)
    assert set(df["sample"]) == {"in_sample", "heldout"}
    assert "Constraint recovery" in (base / "out" / "recovery.md").read_text()


def test_a_run_stopped_after_its_first_evaluation_resumes_with_that_evaluations_recovery(tmp_path):
    from bench.runs import continuous as cont

    run = cont.ContinuousRun("idve_code", "point-wall", "smoke", results=str(tmp_path / "res"))
    first = cont.execute(run, on_eval=lambda step, ev: step == 20)       # a pruner stops it at step 20
    assert first["status"] == "stopped" and "recovery" not in first
    assert [h["step"] for h in json.loads(run.recovery_history().read_text())["history"]] == [20]
    kept = json.loads(run.recovery_history().read_text())["history"][0]
    done = cont.execute(run)
    assert done["status"] == "ok" and [h["step"] for h in done["recovery"]["history"]] == [20, 40]
    assert done["recovery"]["history"][0] == kept                        # the first piece's, not recomputed


def test_a_finished_run_reads_its_networks_back_once_for_every_end_measurement(tmp_path, monkeypatch):
    """The flag shares, the recovery entry and cost.pt read one agent loaded once at the end (beside one load per
    evaluation for its scores); the final in-sample scores are the last evaluation's, taken on the same networks."""
    from bench.runs import continuous as cont

    calls = []
    real = cont.load_agent
    monkeypatch.setattr(cont, "load_agent", lambda run, *a, **k: calls.append(run.method) or real(run, *a, **k))
    run = cont.ContinuousRun("idve_code", "point-wall", "smoke", results=str(tmp_path / "res"))
    record = cont._train(run)
    r = record["recovery"]
    assert record["status"] == "ok" and "final_diagnostics" in record and run.cost_networks().exists()
    assert len(calls) == len(record["history"]) + 1 == 3       # 2 evaluations, then once at the end
    assert r["final"]["in_sample"] == r["history"][-1]["in_sample"] and r["missing_steps"] == [] == r["errors"]
