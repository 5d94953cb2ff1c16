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
