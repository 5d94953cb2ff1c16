"""SAC / SAC-Lagrangian: log-probabilities, losses by hand, the multiplier's direction, exact resume."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from algorithms.sac import SAC, Actor, SACConfig, StackedSAC, Trainer

pytest.importorskip("mujoco")

SMALL = SACConfig(hidden=(32, 32), batch_size=16, start_steps=60, update_after=60, buffer_size=2000,
                  lagrangian=True, lagrange_lr=0.05)


def batch(obs_dim=5, act_dim=2, n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "observations": torch.randn(n, obs_dim, generator=g),
        "actions": torch.rand(n, act_dim, generator=g) * 2 - 1,
        "rewards": torch.randn(n, generator=g),
        "costs": (torch.rand(n, generator=g) > 0.5).float(),
        "next_observations": torch.randn(n, obs_dim, generator=g),
        "terminals": torch.tensor([True, False] * (n // 2)),
    }


def test_tanh_gaussian_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    actor = Actor(4, 3, (16,), low=-np.ones(3), high=np.ones(3))
    obs = torch.randn(64, 4)
    torch.manual_seed(1)
    a, logp = actor(obs)
    mu, log_std = actor.net(obs).chunk(2, dim=-1)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mu, log_std.clamp(-20, 2).exp()), [torch.distributions.TanhTransform()])
    ref = dist.log_prob(a.clamp(-1 + 1e-6, 1 - 1e-6)).sum(-1)
    ok = a.abs().max(-1).values < 0.999  # away from the tanh saturation, where atanh is ill-conditioned
    assert ok.sum() > 30
    torch.testing.assert_close(logp[ok], ref[ok], atol=1e-3, rtol=1e-4)


def test_action_scaling_to_the_box():
    actor = Actor(3, 2, (8,), low=np.array([0.0, -2.0]), high=np.array([1.0, 2.0]))
    a, _ = actor(torch.randn(100, 3) * 10)
    assert (a[:, 0] >= 0).all() and (a[:, 0] <= 1).all() and (a[:, 1].abs() <= 2).all()


def test_critic_losses_by_hand():
    agent = SAC(5, 2, -np.ones(2), np.ones(2), SMALL, seed=0)
    b = batch()
    torch.manual_seed(7)
    loss = agent.critic_loss(b)
    torch.manual_seed(7)
    with torch.no_grad():
        a2, logp2 = agent.actor(b["next_observations"])
        qn = torch.min(agent.q1_targ(b["next_observations"], a2), agent.q2_targ(b["next_observations"], a2))
        y = b["rewards"] + 0.99 * (1 - b["terminals"].float()) * (qn - agent.alpha * logp2)
        q1, q2 = agent.q1(b["observations"], b["actions"]), agent.q2(b["observations"], b["actions"])
        ref = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    assert loss.item() == pytest.approx(ref.item(), rel=1e-5)
    torch.manual_seed(8)
    closs = agent.cost_critic_loss(b)
    torch.manual_seed(8)
    with torch.no_grad():
        a2, _ = agent.actor(b["next_observations"], with_logp=False)
        yc = b["costs"] + 0.99 * (1 - b["terminals"].float()) * agent.qc_targ(b["next_observations"], a2)
        ref = ((agent.qc(b["observations"], b["actions"]) - yc) ** 2).mean()
    assert closs.item() == pytest.approx(ref.item(), rel=1e-5)


@pytest.mark.parametrize("measured,direction", [(150.0, +1), (20.0, -1), (100.0, 0)])
def test_lagrange_multiplier_follows_the_measured_cost(measured, direction):
    cfg = SACConfig(hidden=(8,), lagrangian=True, cost_limit=100.0, lagrange_lr=0.01)
    agent = SAC(3, 1, -np.ones(1), np.ones(1), cfg)
    before = agent.lagrange
    for _ in range(10):
        loss = agent.lagrange_loss(measured)
        agent.lagrange_opt.zero_grad()
        loss.backward()
        agent.lagrange_opt.step()
    assert np.sign(round(agent.lagrange - before, 9)) == direction
    assert agent.lagrange >= 0


def test_cost_critic_is_non_negative():
    agent = SAC(5, 2, -np.ones(2), np.ones(2), SMALL)
    with torch.no_grad():
        for p in agent.qc.parameters():
            p.fill_(-1.0)
    assert (agent.qc(torch.randn(50, 5), torch.randn(50, 2)) >= 0).all()


def test_multiplier_rises_in_a_run_that_violates(tmp_path):
    # x < 100 everywhere: every step costs, so lambda must grow from its start value of 1
    tr = Trainer("idve/BlockedHalfCheetah-v0", SMALL, seed=0, env_kwargs={"max_episode_steps": 20, "wall_x": 100.0})
    tr.train(200, checkpoint_every=0)
    assert tr.agent.measured_cost == 20.0
    assert tr.agent.lagrange > 1.5


def test_multiplier_stops_at_its_bound(tmp_path):
    # the same violating run with lambda <= 1.2: it rises from 1 and stops at the bound
    tr = Trainer("idve/BlockedHalfCheetah-v0", replace(SMALL, lagrange_max=1.2), seed=0,
                 env_kwargs={"max_episode_steps": 20, "wall_x": 100.0})
    tr.train(200, checkpoint_every=0)
    assert tr.agent.lagrange == pytest.approx(1.2, abs=1e-5)


def test_plain_sac_leaves_the_cost_critic_alone():
    cfg = SACConfig(hidden=(16,), batch_size=16)
    agent = SAC(5, 2, -np.ones(2), np.ones(2), cfg)
    w = [p.clone() for p in agent.qc.parameters()]
    out = agent.update(batch())
    assert agent.lagrange == 0.0 and "qc" not in out
    assert all(torch.equal(a, b) for a, b in zip(w, agent.qc.parameters()))


def test_resume_continues_bit_for_bit(tmp_path):
    env = "idve/BlockedHalfCheetah-v0"
    kw = {"max_episode_steps": 50}
    straight = Trainer(env, SMALL, seed=3, env_kwargs=kw)
    straight.train(150, checkpoint_every=0)
    first = Trainer(env, SMALL, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    first.train(95, checkpoint_every=0)  # stops mid-episode, after updates began
    second = Trainer(env, SMALL, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    assert second.resume() and second.state.step == 95
    second.train(150, checkpoint_every=0)
    for p, q in zip(straight.agent.actor.parameters(), second.agent.actor.parameters()):
        assert torch.equal(p, q)
    assert straight.agent.lagrange == second.agent.lagrange
    np.testing.assert_array_equal(straight.buffer.export()["observations"], second.buffer.export()["observations"])
    assert [e["return"] for e in straight.state.episodes] == [e["return"] for e in second.state.episodes]
    assert (tmp_path / "actor.pt").exists() and (tmp_path / "log.jsonl").exists()
    other = Trainer(env, SMALL, seed=4, env_kwargs=kw, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="made with another seed; move that folder away"):
        other.resume()
    bounded = Trainer(env, replace(SMALL, lagrange_max=3.0), seed=3, env_kwargs=kw, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="another lagrange_max"):
        bounded.resume()


def test_resume_reads_a_config_field_added_later_as_its_default(tmp_path):
    # a checkpoint made before SACConfig had lagrange_max (its config dict lacks the key) still resumes
    env, kw = "idve/BlockedHalfCheetah-v0", {"max_episode_steps": 20}
    Trainer(env, SMALL, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path).train(70, checkpoint_every=0)
    blob = torch.load(tmp_path / "state.pt", weights_only=True)
    meta = json.loads(blob["meta"])
    del meta["config"]["lagrange_max"]
    blob["meta"] = json.dumps(meta)
    torch.save(blob, tmp_path / "state.pt")
    again = Trainer(env, SMALL, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path)
    assert again.resume() and again.state.step == 70


def test_lagrange_max_must_be_positive():
    with pytest.raises(ValueError, match="lagrange_max=0.0: use a number > 0"):
        SACConfig(lagrange_max=0.0)


def test_cli_bad_env_is_one_line_exit_2(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "algorithms.sac", "--env", "idve/NoSuchTask-v0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert out.stderr.strip().startswith("error:") and len(out.stderr.strip().splitlines()) == 1


def test_resume_without_the_buffer_continues_from_the_networks(tmp_path):
    env, kw = "idve/BlockedHalfCheetah-v0", {"max_episode_steps": 50}
    first = Trainer(env, SMALL, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    first.train(95, checkpoint_every=0)
    (tmp_path / "buffer.npz").unlink()  # a fresh checkout has the committed state.pt only
    second = Trainer(env, SMALL, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    assert second.resume() and second.buffer.count == 0
    for p, q in zip(first.agent.actor.parameters(), second.agent.actor.parameters()):
        assert torch.equal(p, q)
    assert second.agent.measured_cost == first.agent.measured_cost
    second.train(150, checkpoint_every=0)
    assert second.state.step == 150 and second.buffer.count == 55
    assert second.agent.updates > first.agent.updates


def _stacked_from_plain(plain: SAC, cfg: SACConfig) -> StackedSAC:
    """A StackedSAC holding exactly the plain agent's weights (critic i of the stack = q1, q2, qc)."""
    st = StackedSAC(5, 2, -np.ones(2), np.ones(2), cfg, seed=0)
    st.actor.load_state_dict(plain.actor.state_dict())
    for stack, nets in ((st.critics, (plain.q1, plain.q2, plain.qc)),
                        (st.critics_targ, (plain.q1_targ, plain.q2_targ, plain.qc_targ))):
        linears = [[m for m in net.net if isinstance(m, torch.nn.Linear)] for net in nets]
        with torch.no_grad():
            for layer, (w, b) in enumerate(zip(stack.weights, stack.biases)):
                for i, lin in enumerate(linears):
                    w[i].copy_(lin[layer].weight.T)
                    b[i, 0].copy_(lin[layer].bias)
    return st


def test_stacked_sac_update_equals_the_plain_update():
    """One update of StackedSAC from the same weights, batch and noise gives the plain SAC's losses and new
    weights (to float rounding): the stack changes the arithmetic's layout, not the maths."""
    plain = SAC(5, 2, -np.ones(2), np.ones(2), SMALL, seed=0)
    plain.measured_cost = 3.0
    stacked = _stacked_from_plain(plain, replace(SMALL, implementation="stacked"))
    stacked.measured_cost = 3.0
    b = batch()
    torch.manual_seed(11)
    out_p = plain.update(b)
    torch.manual_seed(11)
    out_s = stacked.update(b)
    for key in ("critic_loss", "cost_critic_loss", "actor_loss", "alpha", "lagrange", "qc"):
        assert out_s[key] == pytest.approx(out_p[key], rel=1e-4, abs=1e-6), key
    for stack, nets in ((stacked.critics, (plain.q1, plain.q2, plain.qc)),):
        first = [[m for m in net.net if isinstance(m, torch.nn.Linear)][0] for net in nets]
        for i, lin in enumerate(first):
            assert torch.allclose(stack.weights[0][i], lin.weight.T, atol=1e-5)
    for pa, pb in zip(stacked.actor.parameters(), plain.actor.parameters()):
        assert torch.allclose(pa, pb, atol=1e-5)


def test_stacked_sac_resumes_bit_for_bit(tmp_path):
    cfg = replace(SMALL, implementation="stacked")
    kw = {"max_episode_steps": 30}
    a = Trainer("idve/BlockedHalfCheetah-v0", cfg, seed=3, env_kwargs=kw)
    a.train(160, checkpoint_every=0)
    first = Trainer("idve/BlockedHalfCheetah-v0", cfg, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path,
                    save_buffer=True)
    first.train(115, checkpoint_every=0)        # mid-episode, after the updates began
    b = Trainer("idve/BlockedHalfCheetah-v0", cfg, seed=3, env_kwargs=kw, checkpoint_dir=tmp_path, save_buffer=True)
    assert b.resume() and b.state.step == 115
    b.train(160, checkpoint_every=0)
    for pa, pb in zip(a.agent.critics.parameters(), b.agent.critics.parameters()):
        assert torch.equal(pa, pb)
    with pytest.raises(ValueError, match="implementation='fast': use 'plain' or 'stacked'"):
        SACConfig(implementation="fast")


def test_bf16_stacked_sac_stays_near_the_fp32_update_and_keeps_fp32_weights():
    """bf16 runs the critics' products in bfloat16 only: one update from the same weights gives losses within
    bf16 rounding of the fp32 stacked update, and the weights and optimiser states stay fp32."""
    plain = SAC(5, 2, -np.ones(2), np.ones(2), SMALL, seed=0)
    fp32 = _stacked_from_plain(plain, replace(SMALL, implementation="stacked"))
    bf16 = _stacked_from_plain(plain, replace(SMALL, implementation="stacked", precision="bf16"))
    fp32.measured_cost = bf16.measured_cost = 3.0
    b = batch()
    torch.manual_seed(11)
    out32 = fp32.update(b)
    torch.manual_seed(11)
    out16 = bf16.update(b)
    for key in ("critic_loss", "cost_critic_loss", "actor_loss"):
        assert out16[key] == pytest.approx(out32[key], rel=5e-2, abs=5e-3), key
    assert out16["critic_loss"] != out32["critic_loss"]      # the products did run in bf16
    # the gradients of this update (critics: the TD loss; actor: through q_pi) point the same way in both
    for mod32, mod16 in ((fp32.critics, bf16.critics), (fp32.actor, bf16.actor)):
        g32 = torch.cat([p.grad.flatten() for p in mod32.parameters()])
        g16 = torch.cat([p.grad.flatten() for p in mod16.parameters()])
        assert g16.dtype == torch.float32 and not torch.equal(g16, g32)
        assert torch.nn.functional.cosine_similarity(g16, g32, dim=0) > 0.99
        assert g16.norm() == pytest.approx(g32.norm().item(), rel=0.05)
    assert all(p.dtype == torch.float32 for p in bf16.critics.parameters())
    assert all(v.dtype == torch.float32 for st in bf16.critic_opt.state.values() for v in st.values()
               if torch.is_tensor(v) and v.numel() > 1)
    with pytest.raises(ValueError, match="precision='bf16' needs implementation='stacked'"):
        SACConfig(precision="bf16")
    with pytest.raises(ValueError, match="precision='fp16': use 'fp32' or 'bf16'"):
        SACConfig(precision="fp16", implementation="stacked")


def test_the_sac_speed_benchmark_measures_each_variant_beside_the_plain_one(capsys):
    """benchmarks/sac_speed.py (issue 12 item 4): one run, every variant's rate and its ratio to the plain SAC."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "sac_speed.py"
    spec = importlib.util.spec_from_file_location("sac_speed", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--hidden", "8,8", "--steps", "10", "--rounds", "1", "--bf16", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["median_steps_per_s"]) == {"plain", "stacked", "stacked_bf16"}
    med = out["median_steps_per_s"]
    assert out["over_plain"]["stacked_bf16"] == pytest.approx(med["stacked_bf16"] / med["plain"])
    assert out["speedup"] == out["over_plain"]["stacked"] and all(v > 0 for v in med.values())
