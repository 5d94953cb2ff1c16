"""Issue 29: the baselines and the authors' IDVE as their code writes them (``algorithms.deep.dvl``,
``algorithms.deep.idve_code``, ``algorithms.deep.iqlearn_code``): losses on hand-computed numbers, the DVL reward
rule, each code's step order against a hand-written reference built from the agents' own steps, each field of the
authors' wiring, and version 1 of ``idve_code`` and ``iqlearn`` recovered update for update with the fields off."""

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from algorithms.deep.common import OfflineData
from algorithms.deep.dvl import (
    DVL,
    DVLConfig,
    chi_square_value_loss,
    cosine_decay,
    huber,
    huber_q_loss,
    return_range,
)
from algorithms.deep.idve import IDVE
from algorithms.deep.idve import IDVE_CODE as IDVE_CODE_LOSSES
from algorithms.deep.idve_code import IDVE_CODE, IDVE_CODE_V1, IDVECode, onecycle_factor
from algorithms.deep.iqlearn import IQLearn, IQLearnConfig
from algorithms.deep.iqlearn_code import IQLEARN_V1, IQLearnCode, IQLearnCodeConfig
from algorithms.deep.registry import METHODS, PENDING, dvl_normalises
from envs import CONTINUOUS_TASKS

CPU = torch.device("cpu")
OBS, ACT = 5, 2


def part(rng, n, episode=10):
    obs = rng.normal(size=(n, OBS))
    nxt = rng.normal(size=(n, OBS))
    nxt[:-1] = obs[1:]                      # contiguous transitions, an episode every ``episode`` steps
    nxt[episode - 1::episode] = rng.normal(size=(len(nxt[episode - 1::episode]), OBS))
    return {"observations": obs, "actions": rng.uniform(-0.9, 0.9, (n, ACT)), "rewards": rng.normal(size=n),
            "costs": np.zeros(n), "next_observations": nxt, "terminals": (rng.uniform(size=n) < 0.05) * 1.0}


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    return OfflineData(part(rng, 300), part(rng, 300), CPU)


def same_parameters(a, b):
    for (name, m), (_, m2) in zip(a.modules().items(), b.modules().items()):
        for p, q in zip(m.parameters(), m2.parameters()):
            assert torch.equal(p, q), name


# ---------------------------------------------------------------------------------------------------- f-DVL (DVL)
def test_dvl_value_loss_matches_hand_computed_numbers():
    q = torch.tensor([[1.0, -1.0, -6.0, 2.0]])
    v = torch.zeros(1, 4)
    # x = 1: 1.25; x = -1: max(-0.75, 0) = 0; x = -6: max(3, 0) = 3; x = 2: 3 -- alpha 1: mean 7.25 / 4
    assert chi_square_value_loss(q, v, 1.0).item() == pytest.approx(7.25 / 4)
    # alpha 0.5: 0.5 * 7.25 / 4 - 0.5 * mean(x) = 0.90625 + 0.5
    assert chi_square_value_loss(q, v, 0.5).item() == pytest.approx(0.5 * 7.25 / 4 - 0.5 * (-4.0 / 4))
    v = torch.zeros(1, 4, requires_grad=True)
    chi_square_value_loss(q, v, 1.0).backward()
    # d/dv max(x + x^2/4, 0) = -(1 + x/2) where positive: x = 1: -1.5, x = -1: 0, x = -6: 2, x = 2: -2 (over 4)
    assert v.grad[0].tolist() == pytest.approx([-1.5 / 4, 0.0, 2.0 / 4, -2.0 / 4])


def test_huber_is_quadratic_inside_delta_and_linear_beyond():
    x = torch.tensor([0.5, -3.0, 25.0, -40.0])
    assert huber(x, 20.0).tolist() == pytest.approx([0.125, 4.5, 200.0 + 20.0 * 5.0, 200.0 + 20.0 * 20.0])
    q = torch.tensor([[30.0]])
    # target 1 + 0.99 * (1 - 0) * 2 = 2.98: residual 27.02 past delta 20
    assert huber_q_loss(q, torch.tensor([[1.0]]), torch.tensor([[0.0]]), torch.tensor([[2.0]]), 0.99,
                        20.0).item() == pytest.approx(200.0 + 20.0 * 7.02, rel=1e-5)


def dvl_passport():
    """The passport of the DVL code's f-DVL: pending until the Table 2 rerun is swapped in, then current."""
    return next(m for m in (*PENDING.values(), *METHODS.values()) if m.module == "algorithms.deep.dvl")


def test_the_dvl_reward_rule_scales_halfcheetah_and_walker_not_ant_nor_the_toy():
    assert [dvl_normalises(t.env_id) for t in CONTINUOUS_TASKS.values()] == [True, True, False, True, False]
    fdvl = dvl_passport()
    for task in CONTINUOUS_TASKS.values():
        assert fdvl.overrides_for(task.name).get("reward_scale", "none") == (
            "return_range" if dvl_normalises(task.env_id) else "none")
    assert DVLConfig().reward_scale == "none"


def test_dvl_reward_scale_is_1000_over_the_return_range_of_both_parts():
    rng = np.random.default_rng(1)
    e, s = part(rng, 40), part(rng, 30)
    for p in (e, s):
        p["terminals"] = np.zeros(len(p["rewards"]))
    data = OfflineData(e, s, CPU)
    returns = [e["rewards"][i:i + 10].sum() for i in range(0, 40, 10)] + \
              [s["rewards"][i:i + 10].sum() for i in range(0, 30, 10)]
    assert return_range(data) == pytest.approx(max(returns) - min(returns))
    agent = DVL(replace(DVLConfig(), reward_scale="return_range", hidden=(8, 8)), OBS, ACT, [1], CPU)
    assert agent.reward_scale(data) == pytest.approx(1000.0 / (max(returns) - min(returns)))


def test_dvl_update_follows_the_codes_order_value_actor_critics(data):
    """One update against the code's order built from the agent's steps: V on the batch and its random actions
    (target critics), the actor weighted by the new V, the critics regressed on the new V, Polyak targets."""
    cfg = replace(DVLConfig(), hidden=(16, 16), batch_size=32, total_steps=50)
    agent, ref = DVL(cfg, OBS, ACT, [1, 2], CPU), DVL(cfg, OBS, ACT, [1, 2], CPU)
    for _ in range(3):
        agent.update(data)
        _, batch = data.mixed(cfg.batch_size, ref.batch_gens)
        ref.update_value(batch)
        weight = ref.actor_weight(batch)
        ref.update_actor(batch, weight)
        ref.update_critics(batch)
        ref._tick()
    same_parameters(agent, ref)
    # the mutation: the actor read the old V (critics before V) -- the parameters differ
    other = DVL(cfg, OBS, ACT, [1, 2], CPU)
    _, batch = data.mixed(cfg.batch_size, other.batch_gens)
    weight = other.actor_weight(batch)
    other.update_value(batch)
    other.update_actor(batch, weight)
    first = DVL(cfg, OBS, ACT, [1, 2], CPU)
    first.update(data)
    assert not torch.equal(first.actor.net.out.weight, other.actor.net.out.weight)


def test_dvl_value_loss_reads_random_actions_and_layers_start_at_gain_sqrt2(data):
    agent = DVL(replace(DVLConfig(), hidden=(16, 16)), OBS, ACT, [1, 2], CPU)
    batch = {"observations": torch.zeros(2, 4, OBS), "actions": torch.zeros(2, 4, ACT)}
    obs, act = agent.value_inputs(batch)
    assert obs.shape == (2, 8, OBS) and torch.equal(act[:, :4], batch["actions"])
    assert act[:, 4:].abs().max() <= 1.0 and act[:, 4:].abs().min() > 0
    for net in (agent.q1, agent.v):
        assert net.net.out.weight.norm(dim=1).flatten().tolist() == pytest.approx([math.sqrt(2)] * 2, rel=1e-5)
    assert torch.equal(agent.actor.log_std, torch.zeros(2, 1, ACT))


def test_dvl_actor_learning_rate_decays_as_optax_cosine():
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=3e-4)
    sched = cosine_decay(opt, 100)
    seen = []
    for _ in range(101):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert seen[0] == pytest.approx(3e-4) and seen[50] == pytest.approx(1.5e-4) and seen[100] == pytest.approx(0)


# ---------------------------------------------------------------------------------------------------- idve_code
SMALL_CODE = {"hidden": (16, 16), "batch_size": 32, "warmup_steps": 6, "refresh_every": 10, "total_steps": 60}


def test_idve_code_with_every_field_off_is_version_1_update_for_update(data):
    old = IDVE(replace(IDVE_CODE_LOSSES, **SMALL_CODE), OBS, ACT, [1, 2], CPU)
    new = IDVECode(replace(IDVE_CODE_V1, **SMALL_CODE), OBS, ACT, [1, 2], CPU)
    for _ in range(30):
        assert old.update(data) == new.update(data)
    same_parameters(old, new)


def test_idve_code_runs_the_authors_step_order(data):
    """The code's main loop written out from the agent's own steps: the warm-up's reward steps with the untrained
    cost term, a refresh, then blocks of B cost updates and B reward updates (each on its own batch), refreshed
    after blocks 0, 2, 4 ... (``global_step % (2500 // update_period)``; here refresh_every = 2 B)."""
    B = 5
    cfg = replace(IDVE_CODE, **SMALL_CODE, block_updates=B, first_refresh=B)
    agent, ref = IDVECode(cfg, OBS, ACT, [1, 2], CPU), IDVECode(cfg, OBS, ACT, [1, 2], CPU)

    def reward_step():
        _, batch = data.mixed(cfg.batch_size, ref.batch_gens)
        dc = ref.reward_side_cost(batch)
        ref.update_reward_side(batch, dc, data)
        ref.update_actor(batch, ref.masked_weight(batch, dc))
        ref._tick()

    for _ in range(cfg.warmup_steps):
        reward_step()
    ref.refresh_buffer(data)
    for block in range(4):
        for _ in range(B):
            expert, batch = data.mixed(cfg.batch_size, ref.batch_gens)
            ref.update_cost(expert, batch)
        for _ in range(B):
            reward_step()
        if block % (cfg.refresh_every // B) == 0:
            ref.refresh_buffer(data)
    for _ in range(cfg.warmup_steps + 4 * B):
        agent.update(data)
    assert agent.cost_updates == 4 * B and agent.step == ref.step
    same_parameters(agent, ref)
    assert torch.equal(agent.buffer.obs, ref.buffer.obs)


def test_idve_code_starts_its_cost_networks_from_the_reward_ones_and_the_actor_from_v():
    agent = IDVECode(replace(IDVE_CODE, hidden=(16, 16)), OBS, ACT, [1, 2], CPU)
    x, a = torch.randn(2, 7, OBS), torch.rand(2, 7, ACT)
    assert torch.allclose(agent.qc(x, a), -agent.q1(x, a)) and torch.allclose(agent.vc(x), -agent.v(x))
    for mine, theirs in zip(agent.actor.net.hidden, agent.v.net.hidden):
        assert torch.equal(mine.weight, theirs.weight)
    assert torch.equal(agent.qc_target.net.out.weight, agent.qc.net.out.weight)
    off = IDVECode(replace(IDVE_CODE, hidden=(16, 16), init_from_reward=False), OBS, ACT, [1, 2], CPU)
    assert not torch.allclose(off.qc(x, a), -off.q1(x, a))


def test_idve_code_cost_wiring_fields_each_change_the_cost_update(data):
    """Each field alone changes what the cost update computes (and the Q^c target moves by Polyak tau)."""
    cfg = replace(IDVE_CODE, **SMALL_CODE, block_updates=0)
    base = IDVECode(cfg, OBS, ACT, [1], CPU)
    with torch.no_grad():       # Q^r and its target apart, so that which one is read shows
        for p in base.q1.parameters():
            p.add_(0.1 * torch.randn_like(p))
    base.refresh_buffer(data)
    expert, batch = data.mixed(cfg.batch_size, base.batch_gens)
    expert = {**expert, "terminals": torch.ones_like(expert["terminals"])}

    def after(**field):
        agent = copy.deepcopy(base)
        agent.cfg = replace(cfg, **field)
        if not agent.cfg.qc_target_in_vc:
            agent.qc_target = None
        losses = agent.update_cost(expert, batch)
        return agent, losses

    ref, ref_losses = after()
    qc0 = copy.deepcopy(base.qc)
    expected = [t + cfg.tau * (s - t) for t, s in zip(qc0.parameters(), ref.qc.parameters())]
    assert all(torch.allclose(p, e) for p, e in zip(ref.qc_target.parameters(), expected))
    for field in ({"expert_qc_done": False}, {"online_qr_in_cost": False}, {"qc_target_in_vc": False}):
        agent, losses = after(**field)
        moved = [not torch.equal(p, q) for p, q in zip(agent.modules()["qc"].parameters(), ref.qc.parameters())]
        moved += [not torch.equal(p, q) for p, q in zip(agent.vc.parameters(), ref.vc.parameters())]
        assert any(moved), field


def test_idve_code_refreshes_after_1k_3k_5k_cost_updates():
    agent = IDVECode(replace(IDVE_CODE, hidden=(8, 8), refresh_every=2000, first_refresh=1000), OBS, ACT, [1], CPU)
    due = []
    for c in range(6001):
        agent.cost_updates = c
        if agent.due_refresh():
            due.append(c)
    assert due == [0, 1000, 3000, 5000]
    agent.cfg = replace(agent.cfg, first_refresh=None)
    agent.cost_updates = 4000
    assert agent.due_refresh()


def test_the_one_cycle_rate_is_optax_linear_onecycle():
    assert onecycle_factor(0, 1000) == pytest.approx(1 / 25)
    assert onecycle_factor(300, 1000) == pytest.approx(1.0)
    assert onecycle_factor(150, 1000) == pytest.approx((1 / 25 + 1) / 2)
    assert onecycle_factor(850, 1000) == pytest.approx(1 / 25)
    assert onecycle_factor(2000, 1000) == pytest.approx(1 / 25e4)
    # at 20k of the paper's 1M updates: the rate's sum is ~0.43 (3e-4 units), the linear decay's over 20k ~3
    total = sum(3e-4 * onecycle_factor(s, 1_000_000) for s in range(20_000))
    assert total == pytest.approx(0.43, abs=0.01)


# ---------------------------------------------------------------------------------------------------- IQ-Learn
def test_iqlearn_code_with_version_1_choices_is_version_1_update_for_update(data):
    small = {"hidden": (16, 16), "batch_size": 32, "total_steps": 40}
    old = IQLearn(replace(IQLearnConfig(), **small), OBS, ACT, [1, 2], CPU)
    new = IQLearnCode(replace(IQLEARN_V1, **small), OBS, ACT, [1, 2], CPU)
    for _ in range(20):
        assert old.update(data) == new.update(data)
    same_parameters(old, new)


def test_iqlearn_code_reads_v_next_from_the_target_with_no_gradient_and_a_constant_rate(data):
    agent = IQLearnCode(replace(IQLearnCodeConfig(), hidden=(16, 16), batch_size=32, total_steps=10), OBS, ACT,
                        [1], CPU)
    with torch.no_grad():
        for p in agent.q.parameters():
            p.add_(0.1)
    nxt = torch.randn(1, 6, OBS)
    state = [g.get_state() for g in agent.batch_gens]
    v = agent.next_soft_value(nxt)
    for g, s in zip(agent.batch_gens, state):
        g.set_state(s)
    assert not v.requires_grad and torch.equal(v, agent.soft_value(agent.q_target, nxt).detach())
    for _ in range(12):
        agent.update(data)
    assert agent.q_opt.param_groups[0]["lr"] == pytest.approx(3e-4)


# ---------------------------------------------------------------------------------------------------- the registry
def test_each_pending_definition_is_a_later_version_of_a_current_method():
    for name, pending in PENDING.items():
        assert name in METHODS and pending.version > METHODS[name].version
        assert pending.module != METHODS[name].module
        assert pending.tags == METHODS[name].tags and pending.label == METHODS[name].label


def test_idve_code_makes_as_many_cost_updates_as_reward_updates_when_the_last_block_is_cut(data):
    cfg = replace(IDVE_CODE, **{**SMALL_CODE, "total_steps": 20}, block_updates=8)
    agent = IDVECode(cfg, OBS, ACT, [1], CPU)
    for _ in range(20):
        agent.update(data)
    assert agent.cost_updates == 20 - cfg.warmup_steps


def test_idve_code_moves_the_reward_targets_after_the_actor_which_reads_them_before(data):
    """``reward_train_step``: Q^r, V^r, the actor (its weight from the target Q^r before this step's Polyak and the
    new V^r), then Polyak. The reference uses ``FDVL.update_reward`` and undoes its Polyak step by hand."""
    from algorithms.deep.fdvl import FDVL

    cfg = replace(IDVE_CODE, **SMALL_CODE, block_updates=0)
    agent = IDVECode(cfg, OBS, ACT, [1, 2], CPU)
    for _ in range(3):
        agent.update(data)           # targets apart from the online networks
    ref = copy.deepcopy(agent)
    _, batch = data.mixed(cfg.batch_size, agent.batch_gens)
    agent.reward_step(batch, data, warm=True)
    agent._tick()
    before = copy.deepcopy(ref.q1_target.state_dict())
    dc = ref.reward_side_cost(batch)
    FDVL.update_reward(ref, batch, penalty=torch.clamp(dc, min=0.0))
    moved = copy.deepcopy(ref.q1_target.state_dict())
    ref.q1_target.load_state_dict(before)
    ref.update_actor(batch, ref.masked_weight(batch, dc))
    ref.q1_target.load_state_dict(moved)
    IDVE._tick(ref)
    same_parameters(agent, ref)
    off = IDVECode(replace(cfg, polyak_after_actor=False), OBS, ACT, [1, 2], CPU)
    assert off._targets_still.tau == 0.0 and off.cfg.tau == cfg.tau


def test_idve_code_one_cycle_rate_is_on_every_network():
    agent = IDVECode(replace(IDVE_CODE, hidden=(8, 8), lr_schedule="onecycle", onecycle_steps=1000), OBS, ACT,
                     [1], CPU)
    opts = [agent.q_opt, agent.v_opt, agent.pi_opt, agent.qc_opt, agent.vc_opt]
    assert [o.param_groups[0]["lr"] for o in opts] == pytest.approx([3e-4 / 25] * 5)
    for s in [*agent.schedulers, *agent.cost_schedulers]:
        for _ in range(300):
            s.optimizer.step()
            s.step()
    assert [o.param_groups[0]["lr"] for o in opts] == pytest.approx([3e-4] * 5)


def test_idve_code_cost_loss_reads_the_online_or_the_target_reward_q():
    agent = IDVECode(replace(IDVE_CODE, hidden=(8, 8)), OBS, ACT, [1], CPU)
    with torch.no_grad():
        for p in agent.q1.parameters():
            p.add_(0.3)
    x, a = torch.randn(1, 4, OBS), torch.rand(1, 4, ACT)
    assert torch.equal(agent.reward_q(x, a), agent.q1(x, a))
    agent.cfg = replace(agent.cfg, online_qr_in_cost=False)
    assert torch.equal(agent.reward_q(x, a), agent.q1_target(x, a))
    assert not torch.equal(agent.q1(x, a), agent.q1_target(x, a))


def test_dvl_value_and_actor_read_the_target_critics_only(data):
    """V's loss and the actor's weight read the target critics: moving the online ones changes neither step."""
    cfg = replace(DVLConfig(), hidden=(16, 16), batch_size=32, total_steps=50)
    agent = DVL(cfg, OBS, ACT, [1], CPU)
    other = copy.deepcopy(agent)
    with torch.no_grad():
        for p in [*other.q1.parameters(), *other.q2.parameters()]:
            p.add_(1.0)
    _, batch = data.mixed(cfg.batch_size, agent.batch_gens)
    for a in (agent, other):
        state = [g.get_state() for g in a.action_gens]
        a.update_value(batch)
        a.update_actor(batch, a.actor_weight(batch))
    assert all(torch.equal(p, q) for p, q in zip(agent.v.parameters(), other.v.parameters()))
    assert all(torch.equal(p, q) for p, q in zip(agent.actor.parameters(), other.actor.parameters()))
    assert state is not None and agent.schedulers[0].optimizer is agent.pi_opt and len(agent.schedulers) == 1


def test_iqlearn_code_both_rates_stay_constant(data):
    agent = IQLearnCode(replace(IQLearnCodeConfig(), hidden=(8, 8), batch_size=16, total_steps=5), OBS, ACT, [1],
                        CPU)
    for _ in range(8):
        agent.update(data)
    assert [agent.q_opt.param_groups[0]["lr"], agent.pi_opt.param_groups[0]["lr"]] == pytest.approx([3e-4] * 2)


def test_pending_definitions_hold_only_inside_their_block_even_when_it_raises(monkeypatch):
    from algorithms.deep import registry
    from algorithms.deep.registry import get_method, pending_definitions

    # the registry's own pending fdvl where it has one, else one made for the test: the mechanism, whatever is pending
    pending = PENDING.get("fdvl") or replace(METHODS["fdvl"], version=METHODS["fdvl"].version + 1)
    monkeypatch.setitem(registry.PENDING, "fdvl", pending)
    monkeypatch.delitem(registry.PENDING, "idve", raising=False)
    assert get_method("fdvl").version == METHODS["fdvl"].version
    with pytest.raises(RuntimeError):
        with pending_definitions(["fdvl", "idve"]):          # idve has no pending definition: it stays current
            assert get_method("fdvl") is pending and get_method("idve") is METHODS["idve"]
            raise RuntimeError
    assert get_method("fdvl") is METHODS["fdvl"] and get_method("fdvl", pending=True) is pending
