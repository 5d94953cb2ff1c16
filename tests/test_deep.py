"""Continuous methods: losses by hand, the violation buffer, and a contract over all five."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from algorithms.common import chi2_f_star, chi2_w_star
from algorithms.deep.common import OfflineData, chi2_f_star_t, chi2_w_star_t, load_checkpoint, save_checkpoint
from algorithms.deep.fdvl import FDVL, FDVL_CHI2, FDVLConfig, dual_value_loss, q_td_loss, weighted_log_likelihood_loss
from algorithms.deep.idve import (
    IDVE,
    IDVE_CODE,
    IDVE_FLOOR,
    IDVE_WO_A,
    IDVE_WO_S,
    IDVEConfig,
    ViolationBuffer,
    absorb_flagged_moves,
    behavioural_gap_loss,
    cost_value_loss,
    hinge_cost_value_loss,
    reward_floor,
)
from algorithms.deep.iqlearn import IQLearn, IQLearnConfig, iq_loss

T = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731


def test_chi_square_torch_matches_numpy():
    y = np.linspace(-5, 5, 41)
    assert np.allclose(chi2_f_star_t(T(y)).numpy(), chi2_f_star(y), atol=1e-6)
    assert np.allclose(chi2_w_star_t(T(y)).numpy(), chi2_w_star(y), atol=1e-6)


def test_q_td_loss_by_hand():
    # gamma 0.5: targets 0 + 0.5*2 = 1 and 1 + 0 (terminal) = 1; errors 0 and 1; mean 0.5
    assert q_td_loss(T([[1, 2]]), T([[0, 1]]), T([[0, 1]]), T([[2, 5]]), 0.5).item() == pytest.approx(0.5)


def test_dual_value_loss_by_hand():
    # x = Q - V = [1, -3]; f* = [1 + 1/4, -1]; lam 0.5
    assert dual_value_loss(T([[1, -3]]), T([[0, 0]]), 0.5).item() == pytest.approx((0.625 - 0.5) / 2)
    assert dual_value_loss(T([[1, -3]]), T([[0, 0]]), 0.5, mask=T([[1, 0]])).item() == pytest.approx(0.625 / 2)
    # a flagged move leaves both terms: with V = 1 there, the (1 - lam) V term does not count either
    assert dual_value_loss(T([[1, -3]]), T([[0, 1]]), 0.5, mask=T([[1, 0]])).item() == pytest.approx(0.625 / 2)
    assert dual_value_loss(T([[1, -3]]), T([[0, 1]]), 0.5).item() == pytest.approx((0.625 + 0.5 * -1 + 0.5) / 2)
    # the initial-state term: V = 2 everywhere, Q = 2: f*(0) = 0, (1 - lam) V = 1
    assert dual_value_loss(T([[2.0]]), T([[2.0]]), 0.5).item() == pytest.approx(1.0)
    # Eq 13 as printed: the mask on f* alone, (1 - lam) V of the flagged move stays
    assert dual_value_loss(T([[1, -3]]), T([[0, 1]]), 0.5, mask=T([[1, 0]]),
                           mask_value_term=False).item() == pytest.approx((0.625 + 0.5) / 2)
    # the authors' (y)_+ with y = Q - V - penalty: y = [1 - 0.5, -3 - 1] -> [0.5, 0]
    assert dual_value_loss(T([[1, -3]]), T([[0, 1]]), 0.5, conjugate="relu",
                           penalty=T([[0.5, 0.0]])).item() == pytest.approx((0.25 + 0.5) / 2)


def test_weighted_log_likelihood_by_hand():
    assert weighted_log_likelihood_loss(T([[-1, -2]]), T([[2, 1]])).item() == pytest.approx(2.0)


def test_behavioural_gap_loss_eq14_by_hand():
    dr_e, dc_e, dr_v = T([[1.0]]), T([[0.5]]), T([[3.0]])
    # as printed: max(dc, 0) in both terms; a violation with dc = -1 counts as dc = 0 and gets no gradient
    dc_v = T([[-1.0]]).requires_grad_()
    loss = behavioural_gap_loss(dr_e, dc_e, dr_v, dc_v, alpha=0.0)
    assert loss.item() == pytest.approx(-0.5 + 3.0)
    loss.backward()
    assert dc_v.grad.item() == 0.0
    # row 24 (idve_floor, idve_code): dc as it is in the violation term
    dc_v = T([[-1.0]]).requires_grad_()
    loss = behavioural_gap_loss(dr_e, dc_e, dr_v, dc_v, alpha=0.0, violation_cost_clip=False)
    assert loss.item() == pytest.approx(-0.5 + 4.0)
    loss.backward()
    assert dc_v.grad.item() == pytest.approx(-1.0)        # raising the violation's cost lowers the loss
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[-1.0]]), -1.0, sparsity=False,
                                violation_cost_clip=False).item() == pytest.approx(-1.5 + 5.0)
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[-1.0]]), 0.0, use_violation=False).item() == pytest.approx(-0.5)
    # clipped: a violation already costly enough contributes nothing
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[5.0]]), 0.0).item() == pytest.approx(-0.5)
    # the authors' form: no clip on the expert term (dr - dc_+ - alpha = 1 - 0.5 - 2 < 0 still counts), the
    # violation term clipped at its own level 0
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[5.0]]), 2.0, expert_clip=False,
                                violation_alpha=0.0).item() == pytest.approx(1.5)
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[5.0]]), 2.0, violation_alpha=0.0).item() == pytest.approx(0.0)


def test_hinge_cost_value_loss_by_hand():
    # our sign: hinge (Q_+ - gamma (1 - d) V(s'))_+ with Q = [2, -1], V(s') = [1, 3], gamma 0.5, d = [0, 1]:
    # [2 - 0.5, 0 - 0]_+ = [1.5, 0]; pull-down 0.1 * mean(V(s')_+) = 0.1 * 2; anchor mean(V_e^2) = 4
    loss = hinge_cost_value_loss(T([[1, 3]]), T([[2, -1]]), T([[0, 1]]), T([[2.0]]), 0.5, 0.1, 1.0)
    assert loss.item() == pytest.approx(0.75 + 0.2 + 4.0)
    # a V(s') already above the discounted-back cost: no hinge
    assert hinge_cost_value_loss(T([[10.0]]), T([[2.0]]), T([[0.0]]), T([[0.0]]), 0.5, 0.0).item() == 0.0


def test_flagged_moves_end_in_the_reward_floor_by_hand():
    assert reward_floor(-0.6, 0.99) == pytest.approx(-60.0) and reward_floor(0.5, 0.99) == 0.0
    batch = {"rewards": T([[0, 1]]), "terminals": T([[0, 1]]), "observations": T([[[1.0], [2.0]]])}
    out = absorb_flagged_moves(batch, keep=T([[0, 1]]), floor=-4.0)
    assert out["rewards"].tolist() == [[-4.0, 1.0]] and out["terminals"].tolist() == [[1.0, 1.0]]
    assert out["observations"] is batch["observations"]
    # Q [1, 2], gamma 0.5, V(s') [2, 5]: targets -4 (flagged, absorbing) and 1 (terminal); errors 5 and 1
    loss = q_td_loss(T([[1, 2]]), out["rewards"], out["terminals"], T([[2, 5]]), 0.5)
    assert loss.item() == pytest.approx((25 + 1) / 2)
    with pytest.raises(ValueError, match="flagged_moves='ignore': use one of 'masked', 'dropped'"):
        IDVEConfig(flagged_moves="ignore")


def test_cost_value_loss_by_hand():
    # u = gamma Q - V = [1, -1]; expectile weights [0.9, 0.1]
    assert cost_value_loss(T([[0, 2]]), T([[1, 1]]), 1.0, 0.9).item() == pytest.approx(0.5)


def test_iq_loss_by_hand():
    # r_hat = 1 - 0.5 * 2 = 0; V(s) - gamma V(s') = 0.5 - 1
    assert iq_loss(T([[1.0]]), T([[0.5]]), T([[2.0]]), T([[0.0]]), 0.5, 0.5).item() == pytest.approx(-0.5)
    # terminal: V(s') = 0, r_hat = 1: -1 + 0.5 + 1 / 2
    assert iq_loss(T([[1.0]]), T([[0.5]]), T([[2.0]]), T([[1.0]]), 0.5, 0.5).item() == pytest.approx(0.0)


def test_violation_buffer_keeps_top_k_and_evicts_lowest_advantage():
    buf = ViolationBuffer(k=2, capacity=3, obs_dim=1, act_dim=1, device="cpu")
    obs = T([[[0], [1], [2], [3]], [[10], [11], [12], [13]]])
    gap = T([[0.1, 0.9, 0.5, 0.7], [5, 4, 3, 2]])
    buf.add(obs, obs, gap, top_k=2)
    assert sorted(buf.obs[0, :, 0].tolist()) == [1, 3] and sorted(buf.obs[1, :, 0].tolist()) == [10, 11]
    buf.add(obs, obs, -gap, top_k=2)
    assert len(buf) == 4
    adv = T([[4, 1, 3, 2], [1, 2, 3, 4]])        # per entry, in buffer order
    kept0 = buf.obs[0, [0, 2, 3], 0].tolist()
    kept1 = buf.obs[1, [1, 2, 3], 0].tolist()
    buf.evict(adv)
    assert len(buf) == 3
    assert sorted(buf.obs[0, :, 0].tolist()) == sorted(kept0)
    assert sorted(buf.obs[1, :, 0].tolist()) == sorted(kept1)
    assert torch.equal(buf.obs, buf.act)           # pairs stay together


def synthetic_data(seed=0, n_expert=200, n_sub=400):
    rng = np.random.default_rng(seed)

    def part(n):
        return {"observations": rng.normal(size=(n, 4)), "actions": np.tanh(rng.normal(size=(n, 2))),
                "rewards": rng.normal(size=n), "costs": (rng.random(n) < 0.2).astype(float),
                "next_observations": rng.normal(size=(n, 4)), "terminals": (rng.random(n) < 0.02).astype(float)}

    return OfflineData(part(n_expert), part(n_sub), torch.device("cpu"))


SMALL = dict(hidden=(16, 16), batch_size=32, total_steps=100)
IDVE_SMALL = dict(SMALL, warmup_steps=3, refresh_every=4, candidates=32, violation_k=8, buffer_size=16)
METHODS = {
    "fdvl": (FDVL, FDVLConfig(**SMALL)),
    "idve": (IDVE, IDVEConfig(**IDVE_SMALL)),
    "idve_wo_s": (IDVE, replace(IDVE_WO_S, **IDVE_SMALL)),
    "idve_wo_a": (IDVE, replace(IDVE_WO_A, **IDVE_SMALL)),
    "idve_code": (IDVE, replace(IDVE_CODE, **IDVE_SMALL)),
    "idve_floor": (IDVE, replace(IDVE_FLOOR, **IDVE_SMALL)),
    "fdvl_chi2": (FDVL, replace(FDVL_CHI2, **SMALL)),
    "iqlearn": (IQLearn, IQLearnConfig(**SMALL)),
}


def params(agent):
    return {f"{m}.{n}": p.detach().clone() for m, mod in agent.modules().items() for n, p in mod.named_parameters()}


@pytest.mark.parametrize("name", list(METHODS))
def test_contract_updates_save_reload_and_seed_stacking(name, tmp_path):
    torch.set_num_threads(1)
    cls, cfg = METHODS[name]
    data = synthetic_data()
    a = cls(cfg, 4, 2, [1, 2], torch.device("cpu"))
    for _ in range(6):
        losses = a.update(data)
    assert all(np.isfinite(v) for v in losses.values())
    save_checkpoint(tmp_path / "ck.pt", a.state_dict())
    b = cls(cfg, 4, 2, [1, 2], torch.device("cpu"))
    b.load_state_dict(load_checkpoint(tmp_path / "ck.pt", torch.device("cpu")))
    for _ in range(4):
        a.update(data)
        b.update(data)
    pa, pb = params(a), params(b)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)          # resume is exact
    # same seed, same parameters; seed 1 alone equals seed 1's slice of the stacked run
    c = cls(cfg, 4, 2, [1], torch.device("cpu"))
    for _ in range(10):
        c.update(data)
    pc = params(c)
    assert all(torch.allclose(pa[k][0], pc[k][0], atol=1e-5) for k in pa)
    assert not all(torch.allclose(pa[k][0], pa[k][1]) for k in pa)   # the two seeds differ
    act = a.act(data.expert["observations"][:5].expand(2, 5, 4))
    assert act.shape == (2, 5, 2) and act.abs().max() <= 1


def test_idve_fills_violation_buffer_only_after_warmup():
    data = synthetic_data()
    agent = IDVE(IDVEConfig(**IDVE_SMALL), 4, 2, [1], torch.device("cpu"))
    for _ in range(3):
        agent.update(data)
    assert len(agent.buffer) == 0
    out = agent.update(data)
    assert len(agent.buffer) == 8 and "qc_loss" in out
    wo_a = IDVE(replace(IDVE_WO_A, **IDVE_SMALL), 4, 2, [1], torch.device("cpu"))
    for _ in range(5):
        wo_a.update(data)
    assert len(wo_a.buffer) == 0


def _one_seed_idve(cfg, **over):
    return IDVE(replace(cfg, **{**IDVE_SMALL, **over}), 4, 2, [1], torch.device("cpu"))


def test_cost_advantage_sign_and_forms_by_hand():
    # zero-initialised last layers (line 1): Q^c and V^c are their biases, so delta^c is known exactly
    agent = _one_seed_idve(IDVEConfig())
    assert agent.cfg.zero_init_cost
    batch = synthetic_data().sample("suboptimal", 6, [torch.Generator().manual_seed(0)])
    assert torch.equal(agent.reward_side_cost(batch), torch.zeros(1, 6))       # line 1: every delta^c is 0
    with torch.no_grad():
        agent.qc.net.out.bias.fill_(1.0)
        agent.vc.net.out.bias.fill_(0.25)
    assert torch.allclose(agent.reward_side_cost(batch), torch.full((1, 6), 0.75))   # Q^c - V^c, not V^c - Q^c
    code = _one_seed_idve(IDVE_CODE, zero_init_cost=True)
    with torch.no_grad():
        code.vc.net.out.bias.fill_(0.25)
    batch["terminals"] = T([[0, 1, 0, 0, 1, 0]])
    # the authors' --use-q False: (1 - done) V^c(s') - V^c(s)
    assert torch.allclose(code.reward_side_cost(batch), T([[0, -0.25, 0, 0, -0.25, 0]]))


def _spy(agent, monkeypatch):
    seen = {}
    orig_reward, orig_actor = agent.update_reward, agent.update_actor

    def update_reward(batch, mask=None, mask_value_term=True, penalty=None):
        seen.update(rewards=batch["rewards"].clone(), terminals=batch["terminals"].clone(), mask=mask,
                    mask_value_term=mask_value_term, penalty=penalty)
        return orig_reward(batch, mask, mask_value_term, penalty)

    def update_actor(batch, weight):
        seen["weight"] = weight.clone()
        seen["adv"] = agent.reward_advantage(batch)
        return orig_actor(batch, weight)

    monkeypatch.setattr(agent, "update_reward", update_reward)
    monkeypatch.setattr(agent, "update_actor", update_actor)
    return seen


@pytest.mark.parametrize("mode", ["masked", "dropped", "absorbing", "penalised"])
def test_learned_cost_reaches_reward_side_and_actor_as_configured(mode, monkeypatch):
    """After the warm-up, moves with delta^c > 0 (here: every other one of the batch) are masked in Eq 13 and
    get no actor weight; a mask forced to all ones or all zeros, or read with the wrong sign, fails here."""
    data = synthetic_data()
    agent = _one_seed_idve(IDVEConfig(), flagged_moves=mode, warmup_steps=0, use_violation_buffer=False)
    dc = torch.tensor([[-1.0, 2.0] * 16])                 # batch 32: even moves allowed, odd ones flagged
    monkeypatch.setattr(agent, "reward_side_cost", lambda batch: dc)
    seen = _spy(agent, monkeypatch)
    out = agent.update(data)
    allowed = (dc <= 0).float()
    assert out["unmasked_fraction"] == pytest.approx(0.5)
    if mode in ("masked", "dropped"):
        assert torch.equal(seen["mask"], allowed) and seen["mask_value_term"] is (mode == "dropped")
    if mode == "absorbing":
        floor = reward_floor(data.min_reward, agent.cfg.gamma)
        assert seen["mask"] is None
        assert torch.all(seen["rewards"][dc > 0] == floor) and torch.all(seen["terminals"][dc > 0] == 1)
    if mode == "penalised":
        assert seen["mask"] is None and torch.equal(seen["penalty"], torch.clamp(dc, min=0.0))
        assert torch.allclose(seen["weight"], agent.weight_of(seen["adv"] - torch.clamp(dc, min=0.0)))
    else:
        assert torch.all(seen["weight"][dc > 0] == 0)                 # flagged: no weight in line 9
        assert torch.allclose(seen["weight"][dc <= 0], agent.weight_of(seen["adv"])[dc <= 0])
        assert seen["weight"][dc <= 0].sum() > 0


def test_least_likely_buffer_rule_and_queue():
    data = synthetic_data(n_expert=40)
    agent = _one_seed_idve(IDVE_CODE, violation_k=5, buffer_size=8)
    agent.refresh_buffer(data)
    obs, act = data.expert["observations"][None], data.expert["actions"][None]
    log_p = agent.actor.log_prob(obs, act)[0]
    want = set(torch.topk(-log_p, 5).indices.tolist())
    got = {int(torch.nonzero((obs[0] == o).all(-1))[0]) for o in agent.buffer.obs[0]}
    assert got == want                                        # the expert states least likely under the actor
    assert torch.allclose(agent.buffer.act, agent.actor.mode(agent.buffer.obs))   # paired with its mean action
    agent.refresh_buffer(data)
    assert len(agent.buffer) == 8                             # a queue: past capacity the oldest leave


def test_reward_scale_is_fdvl_recipe_by_hand():
    # two episodes in the sub-optimal part (returns 3 and -1) and one expert episode (return 5): range 4 and 0
    part = lambda r, t: {"observations": np.zeros((len(r), 4)), "actions": np.zeros((len(r), 2)),  # noqa: E731
                         "rewards": np.array(r, float), "costs": np.zeros(len(r)),
                         "next_observations": np.zeros((len(r), 4)), "terminals": np.array(t, float)}
    data = OfflineData(part([2, 3], [0, 0]), part([1, 2, -1], [0, 1, 0]), torch.device("cpu"))
    assert data.return_range == pytest.approx(4.0)
    fdvl = FDVL(FDVLConfig(**SMALL), 4, 2, [1], torch.device("cpu"))
    assert fdvl.reward_scale(data) == pytest.approx(250.0)
    assert FDVL(replace(FDVL_CHI2, **SMALL), 4, 2, [1], torch.device("cpu")).reward_scale(data) == 1.0
    assert IDVE(IDVEConfig(**IDVE_SMALL), 4, 2, [1], torch.device("cpu")).reward_scale(data) == 1.0
