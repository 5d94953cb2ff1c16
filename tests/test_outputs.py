"""Committed outputs are written only by the canonical runs; every other output names where it came from; a
target with missing inputs writes nothing; tables read at a glance (ours | paper | mark, footnotes)."""

import json
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from bench.options.run_options import RunOptions
from bench.render import outputs
from bench.render.glance import glance_frame, markdown, read_notes
from bench.run import build_parser, main, parse_options


def parse(*argv):
    """The options of ``argv`` as parsed, their overrides not resolved (no --config file is read)."""
    return RunOptions.from_args(build_parser().parse_args(list(argv)))


@pytest.mark.parametrize("argv, canonical", [
    (["table1"], True),
    (["all"], True),
    (["report"], True),
    (["report", "--profile", "quick"], False),         # it would judge Table 2 from another profile's records
    (["all", "--tasks", "blocked-walker"], False),
    (["table2"], True),                                # standard profile, all four tasks: the committed records
    (["table2", "--tasks", "blocked-walker,blocked-halfcheetah,limited-speed-ant,limit-arm-halfcheetah"], True),
    (["table1", "--seeds", "1"], False),
    (["table1", "--lam", "0.45"], False),
    (["table1", "--set", "idve.alpha=-1"], False),
    (["table1", "--config", "x.json"], False),
    (["fig1", "--layout", "mine.json"], False),
    (["gridworld", "--layout", "setting1"], False),
    (["table2", "--profile", "smoke"], False),
    (["table2", "--tasks", "point-wall"], False),
    (["fig6", "--methods", "idve"], False),
    (["fig8", "--fractions", "0.5"], False),
    (["report", "--last-k", "1"], False),              # scores of another K never overwrite paper/'s
    (["table2", "--last-k", "5"], True),
])
def test_one_function_decides_what_is_canonical(argv, canonical):
    args = parse(*argv)
    assert outputs.is_canonical(args) is canonical
    out = outputs.output_dir(args)
    if canonical:
        assert out == Path("paper")
    else:
        assert out.parts[:2] == ("results", "outputs") and out.name.endswith(outputs.provenance(args)["choices_hash"])


def test_non_canonical_folders_are_named_by_profile_and_choices():
    smoke = outputs.output_dir(parse("table2", "--profile", "smoke", "--tasks", "point-wall"))
    assert smoke.name.startswith("smoke-")
    assert outputs.output_dir(parse("table1", "--seeds", "2")).name.startswith("gridworld-")
    assert outputs.output_dir(parse("table1", "--seeds", "2")) != outputs.output_dir(parse("table1", "--seeds", "3"))


def test_paper_is_refused_to_a_non_canonical_run(tmp_path):
    r = main(["table1", "--seeds", "1", "--out", "paper", "--results", str(tmp_path)])
    assert r == 2 and not list(tmp_path.iterdir())


def test_a_non_canonical_table_lands_under_results_and_names_its_source(tmp_path, capsys):
    # the gridworld IDVE variants on a short Adam schedule (this is about where the table goes, not its numbers)
    short = ["reward_warmup_steps=2000", "cost_steps=1000", "reward_steps=500"]
    assert main(["table6", "--seeds", "1", "--lam", "0.45", "--results", str(tmp_path),
                 *[a for s in short for a in ("--set", s)]]) == 0
    (folder,) = (tmp_path / "outputs").iterdir()
    assert folder.name.startswith("gridworld-")
    md = (folder / "table6.md").read_text()
    assert "Not the canonical run" in md and "lam=0.45" in md
    prov = json.loads((folder / "provenance.json").read_text())["files"]
    assert prov["table6.csv"]["choices"] == {"lam": 0.45, "seeds": 1, "set": short}
    # the CSV keeps its columns
    assert list(pd.read_csv(folder / "table6.csv").columns)[:3] == ["setting", "expert_fraction", "method"]


def test_table2_without_records_writes_nothing_and_exits_non_zero(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "table2.md").write_text("committed\n")
    import bench.targets.registry

    monkeypatch.setattr(bench.targets.registry, "_execute", lambda runs, args, label: [])   # every run failed
    r = main(["table2", "--profile", "smoke", "--tasks", "point-wall", "--methods", "idve", "--results",
              str(tmp_path / "res"), "--out", str(out)])
    err = capsys.readouterr().err
    assert r == 2 and "1 of 1 runs have no finished record (first: idve point-wall)" in err and "nothing written" in err
    assert (out / "table2.md").read_text() == "committed\n"
    from bench.render.table2 import write_table2

    with pytest.raises(ValueError, match="no finished records"):
        write_table2([], out, "quick")
    assert sorted(p.name for p in out.iterdir()) == ["table2.md"]


def test_report_without_table2_records_says_so_and_judges_nothing(tmp_path):
    """Verdicts need per-seed scores: without the records (a written table2.csv is not enough) the Table 2 part is
    empty and the note names the command that makes them."""
    out = tmp_path / "out"
    out.mkdir()
    args = RunOptions(profile="quick", results=str(tmp_path / "res"), out=str(out), force=False,
                      methods=None, tasks="blocked-halfcheetah", overrides=None)
    from bench.targets.report_inputs import _table2_part

    recs, note = _table2_part(args)
    assert recs == [] and "not run" in note and "bench.run table2 --profile quick" in note


def test_the_canonical_report_is_refused_while_an_input_is_missing(tmp_path, monkeypatch):
    """A fresh clone has no gridworld records: `report` into paper/ names what to run first and writes nothing
    (so that the committed report never turns to "not run"); into another folder it is written."""
    from bench.options.checks import UsageError
    from bench.targets.registry import report

    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").mkdir()
    args = parse_options(["report", "--out", "paper", "--results", str(tmp_path / "res"), "--speed", "off"])
    with pytest.raises(UsageError, match=r"inputs are missing: table1 \(300 of 300 runs\).*fig8.*bench.run all"):
        report(args, [])
    assert list((tmp_path / "paper").iterdir()) == []
    args = replace(args, out=str(tmp_path / "elsewhere"))
    Path(args.out).mkdir()
    text = Path(report(args, [])["report"]).read_text()
    assert "Not judged here, inputs missing: table1 (300 of 300 runs)" in text and "fig8" in text   # never silent


def test_a_canonical_report_missing_what_it_does_not_run_is_refused_before_any_run(tmp_path, monkeypatch, capsys):
    """Into paper/ with fig8's sweep (and Table 2, Figure 7, the references) missing, ``report`` refuses at once: its
    own runs (table1, table6, fig3, fig4) could not supply them, so none of them starts and paper/ is untouched."""
    from bench.targets import registry

    def no_runs(*a, **kw):
        raise AssertionError("a run started")

    monkeypatch.setattr(registry, "_execute", no_runs)
    paper = Path(__file__).resolve().parent.parent / outputs.PAPER_DIR
    before = {p.name: p.stat().st_mtime_ns for p in paper.iterdir()}
    assert main(["report", "--results", str(tmp_path / "res")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inputs are missing: fig8 (" in err[0] and "table2" in err[0], err
    assert "Traceback" not in err[0]
    assert {p.name: p.stat().st_mtime_ns for p in paper.iterdir()} == before


@pytest.mark.slow
def test_report_on_a_fresh_clone_leaves_git_status_clean(tmp_path):
    """Issue 28 item 10, as written: `report` in a fresh clone of the committed tree (its gridworld records are not
    committed) refuses paper/ before any run, names what to run, and leaves `git status` clean."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(root), str(clone)], check=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("IDVE_SHIPPED_DATA", None)
    out = subprocess.run([sys.executable, "-m", "bench.run", "report"], cwd=clone, env=env, capture_output=True,
                         text=True, timeout=1800)
    assert out.returncode == 2 and "inputs are missing" in out.stderr and "bench.run all" in out.stderr
    assert "Traceback" not in out.stderr
    status = subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True, text=True, check=True)
    assert status.stdout == ""


def test_glance_rows_marks_and_footnotes():
    both = pd.DataFrame([
        {"task": "a", "method": "fdvl", "metric": "cost", "value": 100.0, "std": 5.0, "source": "ours"},
        {"task": "a", "method": "fdvl", "metric": "cost", "value": 102.0, "std": 1.0, "source": "paper"},
        {"task": "b", "method": "fdvl", "metric": "cost", "value": 10.0, "std": 1.0, "source": "ours"},
        {"task": "b", "method": "fdvl", "metric": "cost", "value": 330.24, "std": 79.84, "source": "paper"},
    ])

    def fmt(metric, v, sd):
        return f"{v:.1f} ± {sd:.1f}"

    def differs(metric, ours, paper):
        return abs(ours - paper) > 10

    frame, notes = glance_frame(both, [("a", "fdvl"), ("b", "fdvl")], ["task", "method"], ["task", "method"],
                                {"cost": "cost"}, fmt, differs, {"fdvl": "Offline RL (f-DVL)"},
                                {("b", "fdvl", "cost"): "copy error"})
    assert list(frame.columns) == ["task", "method", "cost ours", "cost paper", "cost ✗"]
    assert list(frame["method"]) == ["Offline RL (f-DVL)"] * 2      # labels from the registry mapping
    assert list(frame["cost ✗"]) == ["", "✗"]
    assert frame["cost paper"][1] == "330.2 ± 79.8 †" and notes == ["† copy error"]
    assert "† copy error" in markdown(frame, notes)


def test_the_papers_copy_error_is_data_in_paper_reference():
    notes = read_notes("table2")
    assert set(notes) == {("limited-speed-ant", "fdvl", "cost"), ("limit-arm-halfcheetah", "fdvl", "cost")}
    assert len(set(notes.values())) == 1 and "330.24" in next(iter(notes.values()))


def test_a_report_of_another_profile_goes_to_its_own_folder_and_says_which_profile(tmp_path):
    from bench.render import outputs

    args = RunOptions(target="report", profile="quick", results=str(tmp_path), out=None)
    try:
        out = outputs.begin(args)
        assert out.parent == tmp_path / "outputs" and out.name.startswith("report-quick-")
        line = outputs.stamp_line()
        assert "profile `quick`" in line and "canonical;" not in line
    finally:
        outputs.end()


def test_the_report_links_each_table_and_figure_that_exists_and_names_the_command_of_each_missing_one(tmp_path):
    from bench.render.report import write_report

    for name in ("table2.md", "table2.csv", "table5.md", "fig6.png", "fig6.pdf"):
        (tmp_path / name).write_text("x")
    text = Path(write_report({}, tmp_path, RunOptions())["report"]).read_text()
    assert "- [Table 2](table2.md) (MuJoCo; [csv](table2.csv))" in text     # only the files that exist are linked
    assert "- [Table 5](table5.md) (MuJoCo datasets)" in text
    assert "- Table 1 (transfer): not made yet, `python -m bench.run table1`" in text
    assert "![fig6](fig6.png)" in text and "Not made yet: `python -m bench.run fig7`." in text
    assert "present once" not in text
