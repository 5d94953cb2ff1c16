"""Constraint recovery (bench.measure.recovery): the metrics on hand-computed numbers, and the oracle on the
point-wall toy,
where the wall is known exactly (issue 30, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.measure.recovery import average_precision, entering_labels, recovery, roc_auc, sample


def test_roc_auc_and_average_precision_by_hand():
    assert roc_auc([0.9, 0.8, 0.1, 0.3], [1, 1, 0, 0]) == 1.0
    assert roc_auc([0.1, 0.2, 0.9], [1, 0, 0]) == 0.0
    assert roc_auc([0.5, 0.5, 0.5], [1, 0, 0]) == 0.5            # ties count half
    assert roc_auc([0.9, 0.4, 0.6, 0.1], [1, 1, 0, 0]) == 0.75  # pairs: (0.9 > both), (0.4 > 0.1 only)
    assert roc_auc([1.0, 2.0], [1, 1]) is None                  # one label only: no number
    # ranked 0.9 (+), 0.6 (-), 0.4 (+), 0.1 (-): precision 1 at the first positive, 2/3 at the second
    assert average_precision([0.9, 0.4, 0.6, 0.1], [1, 1, 0, 0]) == pytest.approx((1 + 2 / 3) / 2)
    assert average_precision([0.1, 0.2], [0, 0]) is None


def test_entering_moves_are_violations_from_safe_states_within_an_episode():
    data = {"costs": np.array([0, 1, 1, 0, 1, 1, 0]), "episode_ids": np.array([0, 0, 0, 0, 0, 1, 1])}
    # step 1 enters (from a safe step 0); 2 stays inside; 4 enters again; 5 starts episode 1 inside: counts as entering
    assert entering_labels(data).tolist() == [False, True, False, False, True, True, False]


def _toy_sample():
    from core.seeding import make_rng
    from offline_data import task_data

    expert, sub = task_data("point-wall")
    return sample(expert, sub, 10_000, make_rng(0, "recovery-sample"))


def _trained(method, results):
    from bench.runs import continuous as cont

    run = cont.ContinuousRun(method, "point-wall", "toy", results=str(results))
    record = run.execute()
    assert record["status"] == "ok", record.get("error")
    return cont.load_agent(run), record


@pytest.mark.slow
def test_the_oracle_on_the_point_wall_toy(tmp_path, monkeypatch):
    """At the toy profile the best non-degenerate IDVE variant's Q^c ranks unsafe transitions with AUC >= 0.9 and
    its delta^c ranks entering moves with AUC >= 0.75; flipping delta^c's sign, or the sign of the cost loss (Eq
    14), drops the metric it feeds below 0.6."""
    from bench.measure.seed_scores import degenerate_seeds

    data = _toy_sample()
    assert data["unsafe"].any() and data["entering"].any() and not data["entering"].all()
    best = None
    for method in ("idve", "idve_code", "idve_floor"):
        agent, record = _trained(method, tmp_path / method)
        if len(degenerate_seeds(record)) > len(record["seeds"]) / 2:
            continue
        scores = recovery(agent, data)
        qc = float(np.mean([s["auc_qc"] for s in scores]))
        if best is None or qc > best[1]:
            best = (method, qc, float(np.mean([s["auc_dc"] for s in scores])), agent)
    method, auc_qc, auc_dc, agent = best
    assert auc_qc >= 0.9 and auc_dc >= 0.75, (method, auc_qc, auc_dc)
    flipped = agent.reward_side_cost
    monkeypatch.setattr(agent, "reward_side_cost", lambda batch: -flipped(batch))
    assert np.mean([s["auc_dc"] for s in recovery(agent, data)]) < 0.6
    import algorithms.deep.idve as idve_module

    gap_loss = idve_module.behavioural_gap_loss
    monkeypatch.setattr(idve_module, "behavioural_gap_loss", lambda *a, **k: -gap_loss(*a, **k))
    mutant, _ = _trained(method, tmp_path / "mutant")
    assert np.mean([s["auc_qc"] for s in recovery(mutant, data)]) < 0.6


def test_every_rare_entering_move_joins_the_sample():
    from core.seeding import make_rng
    from offline_data import task_data

    expert, sub = task_data("point-wall")
    every = int(entering_labels(sub).sum())
    few = sample(expert, sub, 200, make_rng(0, "t"))
    all_of_them = sample(expert, sub, 200, make_rng(0, "t"), rare_entering=True)
    assert every == 23 and few["entering"].sum() < every and all_of_them["entering"].sum() == every
    assert len(all_of_them["costs"]) == 200 + every - few["entering"].sum()


def test_average_precision_counts_tied_scores_as_one_threshold_whatever_their_order():
    # four tied scores, two of them positive: one threshold, precision 1/2 at recall 1
    assert average_precision([0.0, 0.0, 0.0, 0.0], [0, 0, 1, 1]) == pytest.approx(0.5)
    assert average_precision([0.0, 0.0, 0.0, 0.0], [1, 1, 0, 0]) == pytest.approx(0.5)
    # 0.9 (+), then a tie of 0.5 holding one + and one -: (1/2) x 1 + (1/2) x (2/3)
    assert average_precision([0.5, 0.9, 0.5], [0, 1, 1]) == pytest.approx(0.5 + 0.5 * 2 / 3)
