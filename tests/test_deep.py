"""Continuous methods: losses by hand, the violation buffer, and a contract over all five."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from algorithms.common import chi2_f_star, chi2_w_star
from algorithms.deep.common import OfflineData, chi2_f_star_t, chi2_w_star_t, load_checkpoint, save_checkpoint
from algorithms.deep.fdvl import FDVL, FDVLConfig, dual_value_loss, q_td_loss, weighted_log_likelihood_loss
from algorithms.deep.idve import (
    IDVE,
    IDVE_WO_A,
    IDVE_WO_S,
    IDVEConfig,
    ViolationBuffer,
    absorb_flagged_moves,
    behavioural_gap_loss,
    cost_value_loss,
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


def test_weighted_log_likelihood_by_hand():
    assert weighted_log_likelihood_loss(T([[-1, -2]]), T([[2, 1]])).item() == pytest.approx(2.0)


def test_behavioural_gap_loss_eq14_by_hand():
    dr_e, dc_e, dr_v = T([[1.0]]), T([[0.5]]), T([[3.0]])
    dc_v = T([[-1.0]]).requires_grad_()
    loss = behavioural_gap_loss(dr_e, dc_e, dr_v, dc_v, alpha=0.0)
    assert loss.item() == pytest.approx(-0.5 + 4.0)
    loss.backward()
    assert dc_v.grad.item() == pytest.approx(-1.0)        # raising the violation's cost lowers the loss
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[-1.0]]), -1.0, sparsity=False).item() == pytest.approx(-1.5 + 5.0)
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[-1.0]]), 0.0, use_violation=False).item() == pytest.approx(-0.5)
    # clipped: a violation already costly enough contributes nothing
    assert behavioural_gap_loss(dr_e, dc_e, dr_v, T([[5.0]]), 0.0).item() == pytest.approx(-0.5)


def test_flagged_moves_end_in_the_reward_floor_by_hand():
    assert reward_floor(-0.6, 0.99) == pytest.approx(-60.0) and reward_floor(0.5, 0.99) == 0.0
    batch = {"rewards": T([[0, 1]]), "terminals": T([[0, 1]]), "observations": T([[[1.0], [2.0]]])}
    out = absorb_flagged_moves(batch, keep=T([[0, 1]]), floor=-4.0)
    assert out["rewards"].tolist() == [[-4.0, 1.0]] and out["terminals"].tolist() == [[1.0, 1.0]]
    assert out["observations"] is batch["observations"]
    # Q [1, 2], gamma 0.5, V(s') [2, 5]: targets -4 (flagged, absorbing) and 1 (terminal); errors 5 and 1
    loss = q_td_loss(T([[1, 2]]), out["rewards"], out["terminals"], T([[2, 5]]), 0.5)
    assert loss.item() == pytest.approx((25 + 1) / 2)
    with pytest.raises(ValueError, match="flagged_moves='ignore': use 'absorbing' or 'dropped'"):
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
