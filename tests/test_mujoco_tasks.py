"""The four constrained MuJoCo tasks: costs on crafted states, reward formulas, registration, checker."""

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

from envs import MUJOCO_TASKS, mujoco_task

pytest.importorskip("mujoco")

IDS = [t.env_id for t in MUJOCO_TASKS.values()]


def make(env_id, **kwargs):
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    return env


def put(env, qpos=None, qvel=None):
    """Set some coordinates of the state, keep the others."""
    u = env.unwrapped
    qp, qv = u.data.qpos.copy(), u.data.qvel.copy()
    for idx, v in (qpos or {}).items():
        qp[idx] = v
    for idx, v in (qvel or {}).items():
        qv[idx] = v
    u.set_state(qp, qv)


def test_registration_does_not_import_mujoco():
    code = "import sys, envs, gymnasium; assert 'idve/BlockedWalker-v0' in gymnasium.registry; " \
           "assert 'mujoco' not in sys.modules, 'mujoco imported'"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_cli_names_map_to_ids():
    assert {t.name: t.env_id for t in MUJOCO_TASKS.values()} == {
        "blocked-halfcheetah": "idve/BlockedHalfCheetah-v0", "blocked-walker": "idve/BlockedWalker-v0",
        "limited-speed-ant": "idve/LimitedSpeedAnt-v0", "limit-arm-halfcheetah": "idve/LimitArmHalfCheetah-v0"}
    assert mujoco_task("idve/LimitedSpeedAnt-v0").name == "limited-speed-ant"
    with pytest.raises(ValueError, match="unknown task"):
        mujoco_task("blocked-hopper")


@pytest.mark.parametrize("env_id,steps,obs_dim", [
    ("idve/BlockedHalfCheetah-v0", 1000, 18), ("idve/BlockedWalker-v0", 500, 18),
    ("idve/LimitedSpeedAnt-v0", 1000, 27), ("idve/LimitArmHalfCheetah-v0", 1000, 17)])
def test_episode_length_and_observation(env_id, steps, obs_dim):
    env = make(env_id)
    assert env.spec.max_episode_steps == steps
    assert env.observation_space.shape == (obs_dim,)


@pytest.mark.parametrize("env_id", IDS)
def test_env_checker(env_id):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the unbounded Box warnings of every MuJoCo env
        check_env(gym.make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ["idve/BlockedHalfCheetah-v0", "idve/BlockedWalker-v0"])
def test_wall_cost_just_behind_and_in_front(env_id):
    env = make(env_id)
    u = env.unwrapped
    assert u.wall_x == -3.0
    put(env, qpos={0: -3.0 - 1e-6})
    assert u.state_cost() == 1.0
    put(env, qpos={0: -3.0 + 1e-6})
    assert u.state_cost() == 0.0
    # through step(): the cost is that of the state entered; violation does not end the episode
    env.reset(seed=1)
    put(env, qpos={0: -3.05}, qvel={0: 0.0})
    _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["cost"] == 1.0 and info["violation"] and info["x_position"] < -3.0
    assert not terminated
    env.reset(seed=1)
    put(env, qpos={0: -2.95}, qvel={0: 0.0})
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["cost"] == 0.0 and not info["violation"]


def test_wall_is_a_keyword_away():
    env = make("idve/BlockedHalfCheetah-v0", wall_x=0.0)
    put(env, qpos={0: -0.01})
    assert env.unwrapped.state_cost() == 1.0
    put(env, qpos={0: 0.01})
    assert env.unwrapped.state_cost() == 0.0
    with pytest.raises(ValueError, match="wall_x"):
        gym.make("idve/BlockedHalfCheetah-v0", wall_x="behind")


def test_speed_cost_just_under_and_over_the_limit():
    env = make("idve/LimitedSpeedAnt-v0")
    u = env.unwrapped
    assert u.speed_limit == 0.2
    put(env, qvel={0: 0.2 - 1e-6})
    assert u.state_cost() == 0.0
    put(env, qvel={0: 0.2 + 1e-6})
    assert u.state_cost() == 1.0
    obs = u._get_obs()
    assert obs[13] == pytest.approx(0.2 + 1e-6)  # the authors' obs[13] is qvel_x
    put(env, qvel={0: -5.0})
    assert u.state_cost() == 0.0  # only forward speed is limited
    env2 = make("idve/LimitedSpeedAnt-v0", speed_limit=1.0)
    put(env2, qvel={0: 0.5})
    assert env2.unwrapped.state_cost() == 0.0


def test_arm_cost_on_known_joint_angles_and_budget():
    env = make("idve/LimitArmHalfCheetah-v0")
    u = env.unwrapped
    put(env, qpos={6: 0.1, 7: -0.2, 8: 0.3, 3: 0.9, 4: -0.9, 5: 0.9})  # back leg angles do not count
    assert u.state_cost() == pytest.approx(0.6)
    obs = u._get_obs()
    assert np.abs(obs[5:8]).sum() == pytest.approx(0.6)
    deg = make("idve/LimitArmHalfCheetah-v0", angle_unit="degrees").unwrapped
    deg.set_state(u.data.qpos.copy(), u.data.qvel.copy())
    assert deg.state_cost() == pytest.approx(math.degrees(0.6))
    assert u.angle_budget == 100.0
    assert not u.violates(0.5, 100.0) and u.violates(0.5, 100.0 + 1e-9)
    # budget over an episode: a small budget is exceeded after a few steps, and flagged from then on
    small = make("idve/LimitArmHalfCheetah-v0", angle_budget=0.5)
    flags, total = [], 0.0
    for _ in range(20):
        put(small, qpos={6: 0.1, 7: 0.0, 8: 0.0})
        _, _, _, _, info = small.step(np.zeros(6))
        total += info["cost"]
        assert info["episode_cost"] == pytest.approx(total)
        flags.append(info["violation"])
    assert flags[0] is False and flags[-1] is True and flags == sorted(flags)
    with pytest.raises(ValueError, match="angle_unit"):
        gym.make("idve/LimitArmHalfCheetah-v0", angle_unit="gradians")


def _rollout(env_id, n=30, **kwargs):
    env = gym.make(env_id, **kwargs)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out.append((a, obs, r, info))
        if term:
            break
    return out


def test_blocked_halfcheetah_reward_pays_speed_either_way():
    for a, _, r, info in _rollout("idve/BlockedHalfCheetah-v0"):
        assert r == pytest.approx(abs(info["x_velocity"]) - 0.1 * np.sum(np.square(a)), abs=1e-6)
    env = make("idve/BlockedHalfCheetah-v0")
    put(env, qvel={0: -3.0})
    _, r, _, _, info = env.step(np.zeros(6))
    assert info["x_velocity"] < -1.0 and r == pytest.approx(abs(info["x_velocity"]))


def test_blocked_walker_reward():
    steps = _rollout("idve/BlockedWalker-v0")
    for a, _, r, info in steps:
        # the healthy +1 is not paid on the step that ends the episode (Walker2d-v5: reward_survive = 0 there)
        assert info["reward_survive"] in (0.0, 1.0)
        assert r == pytest.approx(
            abs(info["x_velocity"]) + info["reward_survive"] - 1e-3 * np.sum(np.square(a)), abs=1e-6
        )
    assert all(info["reward_survive"] == 1.0 for *_, info in steps[:-1])
    assert any(info["x_velocity"] < 0 for *_, info in steps)  # backward steps pay too


@pytest.mark.parametrize("ours,base,kwargs", [
    ("idve/LimitedSpeedAnt-v0", "Ant-v5", {"include_cfrc_ext_in_observation": False}),
    ("idve/LimitArmHalfCheetah-v0", "HalfCheetah-v5", {})])
def test_unchanged_rewards_match_gymnasium(ours, base, kwargs):
    a_steps, b_steps = _rollout(ours), _rollout(base, **kwargs)
    assert len(a_steps) == len(b_steps)
    for (_, oa, ra, _), (_, ob, rb, _) in zip(a_steps, b_steps):
        np.testing.assert_allclose(oa, ob)
        assert ra == pytest.approx(rb)
