"""bench.speed (the benchmark's keys, the per-machine cache and choice) and the execution settings of runs."""

import json

import pytest
import torch

from bench import speed
from bench.execution import machine_speed
from bench.render import table2
from bench.runs import continuous as cont


def test_execution_settings_change_the_config_but_not_the_run_key(tmp_path):
    plain = cont.ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path))
    fused = cont.ContinuousRun("idve", "point-wall", "smoke", results=str(tmp_path), execution=(("fused_adam", True),))
    assert fused.config().fused_adam is True and plain.config().fused_adam is False
    assert fused.key() == plain.key() and fused.folder() == plain.folder()
    # a field that changes what is learnt is not an execution setting
    with pytest.raises(ValueError, match="precision"):
        cont.ContinuousRun("idve", "point-wall", "smoke", execution=(("precision", "bf16"),)).config()


def _cache(tmp_path, configs):
    path = machine_speed.cache_path(tmp_path, torch.device("cpu"))
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"all_configs": configs}))


def test_choose_reads_the_machine_cache_and_never_picks_bf16_by_itself(tmp_path):
    _cache(tmp_path, [{"k": 5, "precision": "fp32", "fused_adam": False, "aggregate_updates_per_s": 40.0},
                      {"k": 5, "precision": "fp32", "fused_adam": True, "aggregate_updates_per_s": 44.0},
                      {"k": 5, "precision": "bf16", "fused_adam": False, "aggregate_updates_per_s": 400.0}])
    assert machine_speed.choose(torch.device("cpu"), tmp_path) == {"fused_adam": True}


def test_choose_measures_and_caches_when_there_is_no_cache(tmp_path):
    got = machine_speed.choose(torch.device("cpu"), tmp_path, seconds=0.05)
    cached = json.loads(machine_speed.cache_path(tmp_path, torch.device("cpu")).read_text())
    best = max(cached["all_configs"], key=lambda c: c["aggregate_updates_per_s"])
    assert got == {"fused_adam": best["fused_adam"]}
    assert cached["machine"]["id"] == machine_speed.machine_id(torch.device("cpu"))["id"]


def test_the_benchmark_reports_the_issue_keys_consistently(tmp_path, capsys):
    # 2x16 networks: the same grid (fp32 and bf16, fused Adam on and off) at a test's cost
    args = ["--json", "--seconds", "0.05", "--ks", "1", "--hidden", "16,16", "--results", str(tmp_path)]
    assert speed.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["hidden"] == [16, 16] and {c["precision"] for c in out["all_configs"]} == {"fp32", "bf16"}
    for key in ("plain_updates_per_s", "best_aggregate_updates_per_s", "best_over_plain", "peak_fraction",
                "best_config", "fp32_ceiling_over_plain"):
        assert key in out
    assert out["best_over_plain"] == pytest.approx(out["best_aggregate_updates_per_s"] / out["plain_updates_per_s"])
    best = out["best_config"]
    assert max(c["aggregate_updates_per_s"] for c in out["all_configs"]) == out["best_aggregate_updates_per_s"]
    assert best["k"] == 1 and 0 < out["peak_fraction"]
    # the ceiling: plain's FLOP/s times the ceiling is the measured fp32 peak
    assert out["plain_peak_fraction"] * out["fp32_ceiling_over_plain"] == pytest.approx(1.0)
    assert machine_speed.cache_path(tmp_path, torch.device("cpu")).exists()


def _record(method, reward_per_eval, cost_per_eval, steps):
    hist = [{"step": s, "eval": {"per_seed": [{"reward": r + d, "cost": c + d} for d in (-5.0, 0.0, 5.0)]}}
            for s, r, c in zip(steps, reward_per_eval, cost_per_eval)]
    return {"task": "blocked-halfcheetah", "method": method, "profile": "standard", "history": hist}


def test_flatness_judges_the_last_quarter_against_the_seed_spread():
    steps = list(range(1000, 21000, 1000))                 # 20 evaluations; the last quarter is 15k-20k (6 of them)
    flat = _record("fdvl", [float(s) / 100 if s < 15000 else 150.0 for s in steps], [0.0] * 20, steps)
    rising = _record("idve", [float(s) / 100 for s in steps], [0.0] * 20, steps)
    rows = {(r["method"], r["metric"]): r for r in table2.flatness([flat, rising])}
    sd = (2 * 5.0 ** 2 / 2) ** 0.5                           # sample std (ddof = 1) of (-5, 0, 5)
    assert rows[("fdvl", "reward")]["flat"] is True and rows[("fdvl", "reward")]["change"] == pytest.approx(0.0)
    # rising 10 per 1000 steps: a change of 50 over 15k-20k, beyond the seeds' sd of 5
    assert rows[("idve", "reward")]["change"] == pytest.approx(50.0)
    assert rows[("idve", "reward")]["seed_sd"] == pytest.approx(sd) and rows[("idve", "reward")]["flat"] is False
    assert rows[("idve", "reward")]["window_start"] == 15000 and rows[("idve", "reward")]["evaluations"] == 6
    # two evaluations in the window are not judged
    short = _record("fdvl", [1.0, 2.0], [0.0, 0.0], [5000, 20000])
    assert all(r["flat"] is None for r in table2.flatness([short]))


def test_speed_auto_applies_the_cached_choice_to_the_standard_profile_only(tmp_path, monkeypatch):
    from bench.options.run_options import RunOptions
    from bench.targets.mujoco import _cont_runs

    _cache(tmp_path, [{"k": 5, "precision": "fp32", "fused_adam": True, "aggregate_updates_per_s": 44.0},
                      {"k": 5, "precision": "fp32", "fused_adam": False, "aggregate_updates_per_s": 40.0}])

    def runs(profile, speed_mode, target="table2"):
        args = RunOptions(profile=profile, methods="idve,fdvl", tasks="point-wall", results=str(tmp_path),
                          force=False, overrides=None, speed=speed_mode, target=target)
        return _cont_runs(args)

    auto = runs("standard", "auto")
    assert all(r.config().fused_adam is True for r in auto)
    assert all(r.config().fused_adam is False for r in runs("standard", "off"))
    assert all(r.config().fused_adam is False for r in runs("smoke", "auto"))      # tiny profiles: no measuring
    # status does not measure (nor read the cache), and finds the same runs
    def refuse(*a, **k):
        raise AssertionError("status must not choose execution settings")

    monkeypatch.setattr(machine_speed, "choose", refuse)
    status_runs = runs("standard", "auto", target="status")
    assert [r.folder() for r in status_runs] == [r.folder() for r in auto]
    assert all(r.config().fused_adam is False for r in status_runs)


@pytest.fixture
def small_networks(monkeypatch):
    """choose's measurement on 2x16 networks (what these tests check is which cache it trusts; the measurement at
    the benchmark's 2x256 is test_choose_measures_and_caches_when_there_is_no_cache's)."""
    make = machine_speed.make_agent
    monkeypatch.setattr(machine_speed, "make_agent", lambda *a, **kw: make(*a, **{**kw, "hidden": (16, 16)}))


@pytest.mark.parametrize("content", ["[]", "null", "{not json", '{"all_configs": [{"k": 5}]}'])
def test_an_unreadable_cache_is_measured_again_not_a_traceback(tmp_path, content, small_networks):
    path = machine_speed.cache_path(tmp_path, torch.device("cpu"))
    path.parent.mkdir(parents=True)
    path.write_text(content)
    assert set(machine_speed.choose(torch.device("cpu"), tmp_path, seconds=0.01)) == {"fused_adam"}
    assert json.loads(path.read_text())["threads"] == 1        # replaced by a fresh measurement


def test_a_cache_measured_with_other_threads_is_not_used(tmp_path, small_networks):
    _cache(tmp_path, [{"k": 5, "precision": "fp32", "fused_adam": True, "aggregate_updates_per_s": 44.0}])
    path = machine_speed.cache_path(tmp_path, torch.device("cpu"))
    path.write_text(json.dumps({**json.loads(path.read_text()), "threads": 2}))
    machine_speed.choose(torch.device("cpu"), tmp_path, seconds=0.01)
    assert json.loads(path.read_text())["measured_by"] == "bench.speed.choose"


def test_quick_rates_measure_eager_unfused_and_fused_in_turn(monkeypatch):
    """``bench.speed --compiled``'s quick keys: eager, unfused and fused agents timed each round, in an order that
    rotates; the ratios are the medians (and ranges) of the rounds' ratios. Stub agents and rates: the bookkeeping."""
    made, calls = [], []
    per_agent = {1: iter([999.0, 100.0, 100.0, 100.0]), 2: iter([999.0, 200.0, 250.0, 180.0]),
                 3: iter([999.0, 300.0, 250.0, 400.0])}            # the first: the compile warm-up

    def rate(agent, data, seconds):
        calls.append(agent)
        return next(per_agent[agent])

    monkeypatch.setattr(machine_speed, "make_agent", lambda *a, **kw: made.append((a[4:], kw)) or len(made))
    monkeypatch.setattr(machine_speed, "updates_per_s", rate)
    got = machine_speed.quick_rates(torch.device("cpu"), None, seconds=0.1, backend="inductor", repeats=3)
    assert [m[1].get("fused_graph", True) for m in made] == [True, False, True]
    assert [m[0][:1] for m in made] == [(), ("inductor",), ("inductor",)]      # eager, then the two compiled
    assert calls[3:] == [1, 2, 3, 2, 3, 1, 3, 1, 2]                            # each round starts one later
    assert got["quick_eager_updates_per_s"] == [100.0, 100.0, 100.0]
    assert got["quick_unfused_updates_per_s"] == [200.0, 250.0, 180.0]
    assert got["quick_compiled_updates_per_s"] == [300.0, 250.0, 400.0]
    assert got["quick_compiled_over_eager"] == 3.0 and got["quick_compiled_over_eager_range"] == [2.5, 4.0]
    assert got["quick_unfused_over_eager"] == 2.0 and got["quick_unfused_over_eager_range"] == [1.8, 2.5]
    assert got["quick_fused_over_unfused"] == 1.5
    assert got["quick_fused_over_unfused_range"] == pytest.approx([1.0, 400 / 180])
