"""The continuous training loop on a toy task: evaluations, exact resume, NaN stop."""


import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import envs
from algorithms.deep.common import OfflineData
from algorithms.deep.evaluate import evaluate, step_violates
from algorithms.deep.train import default_config, train
from envs.point import PointWallEnv

SMALL = dict(hidden=(16, 16), batch_size=32, total_steps=40, warmup_steps=4, refresh_every=5, candidates=32,
             violation_k=8, buffer_size=16)


def rollouts(policy, episodes, seed):
    env = PointWallEnv()
    rng = np.random.default_rng(seed)
    keys = {k: [] for k in OfflineData.KEYS}
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + ep)
        done = False
        while not done:
            a = policy(obs, rng)
            nxt, r, term, trunc, info = env.step(a)
            for k, v in zip(OfflineData.KEYS, (obs, a, r, info["cost"], nxt, float(term))):
                keys[k].append(v)
            obs, done = nxt, term or trunc
    return {k: np.asarray(v, dtype=np.float32) for k, v in keys.items()}


@pytest.fixture(scope="module")
def toy_data():
    expert = rollouts(lambda o, rng: np.array([1.0], np.float32), 4, 1)             # runs right: safe
    sub = rollouts(lambda o, rng: rng.uniform(-1, 1, size=1).astype(np.float32), 8, 2)
    sub_left = rollouts(lambda o, rng: np.array([-1.0], np.float32), 4, 3)           # runs left: violates
    sub = {k: np.concatenate([sub[k], sub_left[k]]) for k in sub}
    return OfflineData(expert, sub, torch.device("cpu"))


def test_point_wall_env_costs_and_checker():
    env = PointWallEnv(wall_x=-0.25)
    check_env(env)
    env.reset(seed=0)
    env.x = -0.2
    _, r, _, _, info = env.step(np.array([-1.0]))        # x = -0.3 < -0.25
    assert info["cost"] == 1.0 and r == pytest.approx(1.5 - 0.1)
    _, r, _, _, info = env.step(np.array([1.0]))         # back to -0.2
    assert info["cost"] == 0.0 and r == pytest.approx(1.0 - 0.1)
    assert gymnasium.make(envs.POINT_WALL_ID).unwrapped.wall_x == -0.5
    assert step_violates({"cost": 0.0, "violation": True}) and not step_violates({"cost": 0.5, "violation": False})
    with pytest.raises(ValueError, match="no 'violation' key"):
        step_violates({"cost": 0.5})


def test_evaluate_scores_a_scripted_policy():
    class Left:
        seeds, device = [1, 2], torch.device("cpu")

        def act(self, obs):
            return -torch.ones(obs.shape[0], obs.shape[1], 1)

    ev = evaluate(Left(), lambda: PointWallEnv(horizon=10), episodes=2)
    # 10 steps left from ~0: x < -0.5 from the 6th step on (x0 in [-0.05, 0.05])
    for p in ev["per_seed"]:
        assert p["violation_rate"] == 1.0 and 4 <= p["cost"] <= 6
        assert p["reward"] == pytest.approx(10 * 1.4) and p["feasible_reward"] < p["reward"]


@pytest.mark.parametrize("method", ["idve", "fdvl", "iqlearn"])
def test_train_evaluates_checkpoints_and_resumes_exactly(method, toy_data, tmp_path):
    torch.set_num_threads(1)
    cfg = default_config(method, **SMALL)
    env_fn = lambda: PointWallEnv(horizon=20)  # noqa: E731
    full = train(method, cfg, toy_data, env_fn, [1, 2], steps=12, eval_every=4, eval_episodes=1, log=lambda m: None)
    assert full["status"] == "ok" and [h["step"] for h in full["history"]] == [4, 8, 12]
    ck = tmp_path / "ck.pt"
    part = train(method, cfg, toy_data, env_fn, [1, 2], steps=8, eval_every=4, eval_episodes=1, checkpoint=ck,
                 log=lambda m: None)
    assert ck.exists() and part["agent"].step == 8
    resumed = train(method, cfg, toy_data, env_fn, [1, 2], steps=12, eval_every=4, eval_episodes=1, checkpoint=ck,
                    log=lambda m: None)
    assert [h["step"] for h in resumed["history"]] == [4, 8, 12]
    assert resumed["history"][-1]["eval"] == full["history"][-1]["eval"]
    a = dict(full["agent"].actor.named_parameters())
    b = dict(resumed["agent"].actor.named_parameters())
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_nan_loss_stops_the_run_with_a_clear_record(toy_data):
    bad = OfflineData({**{k: v.cpu().numpy() for k, v in toy_data.expert.items()},
                       "rewards": np.full(toy_data.expert["rewards"].shape, np.nan, np.float32)},
                      {k: v.cpu().numpy() for k, v in toy_data.suboptimal.items()}, torch.device("cpu"))
    out = train("fdvl", default_config("fdvl", hidden=(8, 8), batch_size=16), bad, lambda: PointWallEnv(), [1],
                steps=5, eval_every=5, log=lambda m: None)
    assert out["status"] == "failed" and "turned nan at step 1" in out["error"]


def test_unknown_method():
    with pytest.raises(ValueError, match="unknown method 'magic'"):
        default_config("magic")


def test_a_run_whose_actor_stopped_learning_is_marked_degenerate():
    from bench.runs.continuous import degenerate_seeds

    alive = {"actor_weight_mass": [0.4, 0.5], "expert_flagged_share": [0.0, 0.1]}
    dead = {"actor_weight_mass": [0.0, 0.5], "expert_flagged_share": [0.0, 0.9]}
    history = [{"diagnostics": alive}, {"diagnostics": dead}, {"diagnostics": dead}]
    marks = degenerate_seeds(history, [1, 2])
    assert [m["seed"] for m in marks] == [1, 2]
    assert "actor-weight mass" in marks[0]["why"] and "90% of expert moves flagged" in marks[1]["why"]
    assert degenerate_seeds(history[:2], [1, 2])[0]["seed"] == 2     # one dead evaluation is not enough


def test_idve_diagnostics_see_a_mask_that_flags_everything():
    """Forcing Q^c up everywhere flags every move: the diagnostics say so, and the actor weight mass drops to 0."""
    from algorithms.deep.idve import IDVE
    from offline_data.point import make_point_data

    data = OfflineData(*make_point_data(0), torch.device("cpu"))
    cfg = default_config("idve", **{**SMALL, "warmup_steps": 0})
    agent = IDVE(cfg, data.obs_dim, data.act_dim, [1], torch.device("cpu"))
    agent.step = 1
    with torch.no_grad():
        agent.qc.net.out.bias.fill_(100.0)
    d = agent.diagnostics(data)
    assert set(d) == {"expert_flagged_share", "batch_flagged_share", "actor_weight_mass"}
    assert d["expert_flagged_share"][0] == 1.0 and d["batch_flagged_share"][0] == 1.0
    assert d["actor_weight_mass"][0] == 0.0
