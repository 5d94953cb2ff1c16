"""benchmarks/training_length.py: the last-quarter summary of a training curve (means over its evaluations and
per seed, by hand)."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("training_length", ROOT / "benchmarks" / "training_length.py")
tl = importlib.util.module_from_spec(spec)
spec.loader.exec_module(tl)


def point(step, costs, rewards):
    return {"step": step, "reward": sum(rewards) / len(rewards), "cost": sum(costs) / len(costs),
            "violation_rate": 0.0, "per_seed": [{"reward": r, "cost": c} for r, c in zip(rewards, costs)]}


def test_last_quarter_averages_the_evaluations_from_three_quarters_of_training():
    curve = [point(25, [100.0, 100.0], [0.0, 0.0]), point(50, [90.0, 90.0], [1.0, 1.0]),
             point(75, [0.0, 30.0], [10.0, 20.0]), point(100, [10.0, 50.0], [30.0, 40.0])]
    lq = tl.last_quarter(curve, steps=100)
    assert lq["from_step"] == 75 and lq["evaluations"] == 2
    assert lq["cost"] == pytest.approx((15.0 + 30.0) / 2)          # the evaluations' seed means, averaged
    assert lq["reward"] == pytest.approx((15.0 + 35.0) / 2)
    assert lq["cost_per_seed"] == pytest.approx([5.0, 40.0])


def test_no_evaluation_in_the_last_quarter_gives_none():
    assert tl.last_quarter([point(10, [1.0], [1.0])], steps=100) is None


@pytest.mark.parametrize("argv, says", [(["--seeds", "1,x"], "--seeds '1,x'"), (["--method", "nope"], "'nope'"),
                                        (["--steps", "0"], "--steps 0")])
def test_bad_input_is_one_line_and_exit_2(argv, says, capsys):
    assert tl.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err and err.startswith("error:")


def finished_run(tmp_path, with_checkpoint: bool):
    folder = tmp_path / "training-length" / "fdvl" / "blocked-walker" / "seeds101-102-steps100-every50"
    folder.mkdir(parents=True)
    old = {"status": "ok", "steps": 100, "git_commit": "trainer", "curve": [{"step": 50}, {"step": 100}]}
    (folder / "curve.json").write_text(json.dumps(old))
    if with_checkpoint:
        from algorithms.deep.common import save_checkpoint

        ev = [{"mean": {"reward": 1.5, "cost": 20.0, "violation_rate": 0.5},
               "per_seed": [{"reward": 1.0, "cost": 0.0}, {"reward": 2.0, "cost": 40.0}]},
              {"mean": {"reward": 3.0, "cost": 5.0, "violation_rate": 0.5},
               "per_seed": [{"reward": 2.0, "cost": 10.0}, {"reward": 4.0, "cost": 0.0}]}]
        save_checkpoint(folder / "checkpoint.pt", {"history": [{"step": 50, "eval": ev[0]},
                                                               {"step": 100, "eval": ev[1]}]})
    return folder, ["--task", "blocked-walker", "--seeds", "101,102", "--steps", "100", "--every", "50",
                    "--results", str(tmp_path)]


def test_a_finished_run_rewrites_its_curve_from_the_checkpoint_keeping_who_trained_it(tmp_path):
    folder, argv = finished_run(tmp_path, with_checkpoint=True)
    assert tl.main(argv) == 0
    rec = json.loads((folder / "curve.json").read_text())
    assert rec["git_commit"] == "trainer" and rec["curve_rewritten_by"]
    assert [c["per_seed"][1]["cost"] for c in rec["curve"]] == [40.0, 0.0]
    assert rec["last_quarter"]["from_step"] == 100 and rec["last_quarter"]["cost_per_seed"] == [10.0, 0.0]


def test_a_finished_run_without_its_checkpoint_is_left_as_it_is(tmp_path, capsys):
    folder, argv = finished_run(tmp_path, with_checkpoint=False)
    before = (folder / "curve.json").read_text()
    assert tl.main(argv) == 0
    assert (folder / "curve.json").read_text() == before
    assert "done already" in capsys.readouterr().err


def evaluation(cost):
    return {"mean": {"reward": 1.0, "cost": cost, "violation_rate": 0.0},
            "per_seed": [{"reward": 1.0, "cost": cost}, {"reward": 1.0, "cost": cost}]}


def fake_training(monkeypatch, seen: list):
    """``train`` replaced by two evaluations (steps 50 and 100, checkpointed as the real one does); ``seen`` gets
    the record on disk when it is called and after each evaluation."""
    import algorithms.deep.common as common
    import algorithms.deep.train as training
    import offline_data

    def read(folder):
        out = folder / "curve.json"
        return json.loads(out.read_text()) if out.exists() else None

    def train(method, cfg, data, env_fn, seeds, steps, every, episodes, checkpoint, device, on_eval):
        history = [{"step": h["step"], "eval": h["eval"]} for h in
                   (common.load_checkpoint(checkpoint, device)["history"] if checkpoint.exists() else [])]
        seen.append(read(checkpoint.parent))
        for step in (50, 100):
            if history and history[-1]["step"] >= step:
                continue
            history.append({"step": step, "eval": evaluation(float(step))})
            common.save_checkpoint(checkpoint, {"history": history})
            on_eval(step, evaluation(float(step)))
            seen.append(read(checkpoint.parent))
        return {"status": "ok", "history": history}

    monkeypatch.setattr(training, "train", train)
    monkeypatch.setattr(common, "OfflineData", lambda expert, sub, device: None)
    monkeypatch.setattr(offline_data, "task_data", lambda task: (None, None))


ARGV = ["--task", "blocked-walker", "--seeds", "101,102", "--steps", "100", "--every", "50"]


def test_the_curve_so_far_is_on_disk_after_each_evaluation(tmp_path, monkeypatch):
    seen: list = []
    fake_training(monkeypatch, seen)
    assert tl.main(ARGV + ["--results", str(tmp_path)]) == 0
    assert seen[0] is None
    assert (seen[1]["status"], seen[1]["steps_done"], [c["cost"] for c in seen[1]["curve"]]) == ("running", 50, [50.0])
    final = json.loads(next(tmp_path.rglob("curve.json")).read_text())
    assert final["status"] == "ok" and final["steps_done"] == 100 and final["last_quarter"]["cost"] == 100.0
    assert final["git_commit"] and final["config"]["total_steps"] == 100


def test_a_resumed_run_writes_the_checkpoint_curve_before_it_trains_on(tmp_path, monkeypatch):
    from algorithms.deep.common import save_checkpoint

    folder = tmp_path / "training-length" / "fdvl" / "blocked-walker" / "seeds101-102-steps100-every50"
    folder.mkdir(parents=True)
    save_checkpoint(folder / "checkpoint.pt", {"history": [{"step": 50, "eval": evaluation(7.0)}]})
    seen: list = []
    fake_training(monkeypatch, seen)
    assert tl.main(ARGV + ["--results", str(tmp_path)]) == 0
    assert seen[0]["status"] == "running" and [c["cost"] for c in seen[0]["curve"]] == [7.0]
    assert [c["cost"] for c in json.loads((folder / "curve.json").read_text())["curve"]] == [7.0, 100.0]


# ------------------------------------------------------------- curves of another definition of the method (issue 28)
def curve_of_config(tmp_path, config: dict) -> Path:
    folder = tmp_path / "training-length" / "fdvl" / "blocked-walker" / "seeds101-102-steps100-every50"
    folder.mkdir(parents=True)
    curve = [{"step": s, "reward": 1.0, "cost": float(s), "violation_rate": 0.0} for s in range(10, 110, 10)]
    (folder / "curve.json").write_text(json.dumps({
        "method": "fdvl", "task": "blocked-walker", "seeds": [101, 102], "steps": 100, "every": 10, "status": "ok",
        "config": config, "curve": curve}))
    return folder / "curve.json"


def todays_config(steps=100) -> dict:
    from bench.runs.training_length import curve_config

    return json.loads(json.dumps(curve_config("fdvl", "blocked-walker", steps).to_dict()))


def test_a_curve_knows_whether_it_is_of_todays_definition():
    from bench.runs.training_length import is_current

    today = todays_config()
    assert today["total_steps"] == 100
    curve = {"method": "fdvl", "task": "blocked-walker", "steps": 100, "config": today}
    assert is_current(curve)
    assert not is_current({**curve, "config": {**today, "tau": today["tau"] / 2}})     # another value
    assert not is_current({**curve, "config": {k: v for k, v in today.items() if k != "gamma"}})   # other fields
    assert not is_current({**curve, "steps": 200})                                     # another length


def test_a_curve_of_another_definition_is_refused_not_taken_for_done(tmp_path, capsys):
    path = curve_of_config(tmp_path, {**todays_config(), "tau": 0.123})
    before = path.read_text()
    assert tl.main(ARGV + ["--results", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "another definition of fdvl" in err
    assert path.read_text() == before
    path.write_text(before.replace('"tau": 0.123', f'"tau": {todays_config()["tau"]}'))    # today's: done already
    assert tl.main(ARGV + ["--results", str(tmp_path)]) == 0
    assert "done already" in capsys.readouterr().err


def test_the_report_marks_the_curves_of_an_earlier_definition(tmp_path):
    from bench.render.report import _training_length
    from bench.targets.report_inputs import _training_length_rows

    curve_of_config(tmp_path, todays_config())
    rows = _training_length_rows(tmp_path)
    assert [r["current"] for r in rows] == [True]
    text = "\n".join(_training_length({"training_length": rows}))
    assert "earlier" not in text and "| blocked-walker | 101,102 | 100 of 100 | 25.0 | 85.0 |" in text
    other = tmp_path / "other"
    curve_of_config(other, {**todays_config(), "tau": 0.123})
    rows = _training_length_rows(other)
    assert [r["current"] for r in rows] == [False]
    text = "\n".join(_training_length({"training_length": rows}))
    assert "All 1 curves were trained with an earlier definition of f-DVL" in text
    assert "| blocked-walker (earlier f-DVL) | 101,102 |" in text
