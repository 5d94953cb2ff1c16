"""Does a learned cost identify the constraint? Scores of a trained agent against the task's true cost (issue 30).

Two labels, matched to what is scored:

- ``unsafe``: the transition's true cost is positive (``costs > 0``: the state entered is unsafe); scored by
  Q^c(s, a) (a cost value is high inside the unsafe set too);
- ``entering``: a violating move from a safe state (c(s) = 0, c(s') > 0; c(s) is the cost of the transition that
  entered s in the same episode, 0 at an episode's start); scored by delta^c, the quantity that flags a move (it is
  near 0 inside the unsafe set by design).

ROC-AUC (ties count half) and average precision for both, and precision / recall of the flagged moves (delta^c >
``tolerance``) against ``entering``. A sample with one label only has no AUC (None, said).

A step is unsafe when its cost is above the task's ``envs.constraint_variables.step_cost_threshold``: 0 for the
indicator costs; for Limit Arm, whose constraint is a budget over the episode, the budget's per-step share
(DEVIATIONS.md). IQ-Learn learns no cost: its negated recovered reward -r_hat(s, a) is scored in both roles
(the paper's Figure 7 comparison), with no flag rule.

Where: ``in_sample`` is a fixed, stratified sample of the task's data (``SAMPLE_SIZE``, half expert, plus every
entering move: ``sample``'s ``rare_entering``; what the networks were trained on, as Figure 7 reads it), scored at
every evaluation; ``heldout`` is transitions no network
saw, fresh rollouts of the final policies (``HELDOUT_EPISODES`` per seed, Gaussian action noise
``HELDOUT_NOISE``, so that both labels occur), pooled over the seeds and scored once at the end.
"""

from __future__ import annotations

import numpy as np


def roc_auc(scores, labels) -> float | None:
    """P(score of a positive > score of a negative) + half the ties; None without both classes."""
    s, y = np.asarray(scores, dtype=float), np.asarray(labels, dtype=bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return None
    order = np.argsort(np.concatenate([pos, neg]), kind="mergesort")
    ranks = np.empty(len(order))
    values = np.concatenate([pos, neg])[order]
    # average ranks over ties (1-based)
    _, first, counts = np.unique(values, return_index=True, return_counts=True)
    avg = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def average_precision(scores, labels) -> float | None:
    """Average precision, sum over distinct score thresholds (highest first) of (recall gain) x precision there,
    so tied scores count as one threshold whatever their order; None without positives or negatives."""
    s, y = np.asarray(scores, dtype=float), np.asarray(labels, dtype=bool)
    if y.all() or not y.any():
        return None
    order = np.argsort(-s, kind="mergesort")
    s, hits = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]       # the last row of each run of equal scores
    tp = np.cumsum(hits)[last]
    precision = tp / (last + 1)
    recall = tp / hits.sum()
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def unsafe_labels(data: dict, threshold: float = 0.0) -> np.ndarray:
    """The transition's cost (of the state entered) is above ``threshold``."""
    return np.asarray(data["costs"], dtype=float) > threshold


def entering_labels(data: dict, threshold: float = 0.0) -> np.ndarray:
    """c(s) = 0 and c(s') > 0 (costs above ``threshold``), with c(s) the cost of the transition into s within its
    episode."""
    cost = unsafe_labels(data, threshold)
    ids = np.asarray(data["episode_ids"])
    before = np.zeros_like(cost)
    before[1:] = cost[:-1] & (ids[1:] == ids[:-1])
    return cost & ~before


def sample(expert: dict, suboptimal: dict, n: int, rng: np.random.Generator, threshold: float = 0.0,
           rare_entering: bool = False) -> dict:
    """A fixed sample of about ``n`` transitions, half from each part (all of a part that is smaller), with the
    two labels; keys as in the data plus ``unsafe``, ``entering`` and ``expert`` (which part a row is from).
    ``rare_entering``: every entering move of a part also joins (at most ``n // 4`` per part, drawn at random
    beyond that): they are rare (41 of Blocked Walker's 100k sub-optimal transitions), so a random 10k would hold a
    handful; the AUCs do not depend on the share of positives, the average precisions are at the sample's."""
    out: dict = {}
    for is_expert, part in ((True, expert), (False, suboptimal)):
        labels = {"unsafe": unsafe_labels(part, threshold), "entering": entering_labels(part, threshold),
                  "expert": np.full(len(part["costs"]), is_expert)}
        m = len(part["costs"])
        take = rng.choice(m, size=min(m, n // 2), replace=False)
        if rare_entering:
            extra = np.setdiff1d(np.flatnonzero(labels["entering"]), take)
            if len(extra) > n // 4:
                extra = rng.choice(extra, size=n // 4, replace=False)
            take = np.concatenate([take, extra])
        take = np.sort(take)
        for key in ("observations", "actions", "next_observations", "terminals", "costs"):
            out.setdefault(key, []).append(np.asarray(part[key])[take])
        for key, v in labels.items():
            out.setdefault(key, []).append(v[take])
    return {k: np.concatenate(v) for k, v in out.items()}


def _stacked(agent, data: dict):
    import torch

    k = len(agent.seeds)

    def stack(key):
        x = torch.as_tensor(np.asarray(data[key], dtype=np.float32), device=agent.device)
        x = x[:, None] if x.ndim == 1 else x
        return x[None].expand(k, *x.shape)

    return {"observations": stack("observations"), "actions": stack("actions"),
            "next_observations": stack("next_observations"), "terminals": stack("terminals")[..., 0]}


def _values(agent, data: dict):
    """Q^c(s, a) and the delta^c the reward side reads, [K, N] arrays, on ``data``."""
    import torch

    batch = _stacked(agent, data)
    with torch.no_grad():
        qc = agent.qc(batch["observations"], batch["actions"]).float().cpu().numpy()
        dc = agent.reward_side_cost(batch).float().cpu().numpy()
    return qc, dc


def _scores(agent, data: dict):
    """What ranks unsafe transitions and what ranks entering moves, [K, N] each, and whether the second has a
    flag rule (delta^c > tolerance): Q^c and delta^c of a cost learner; -r_hat twice for a reward recoverer."""
    if learns_cost(agent):
        qc, dc = _values(agent, data)
        return qc, dc, True
    neg = -recovered_reward(agent, data)
    return neg, neg, False


def recovered_reward(agent, data: dict) -> np.ndarray:
    """r_hat(s, a), [K, N]. Its soft V(s') samples an action from the agent's ``batch_gens``: for the score they
    are fresh generators of a purpose of their own (then put back), so the same networks give the same numbers
    and the agent's training draws are untouched."""
    import torch

    from algorithms.deep.common import seed_generators

    b = _stacked(agent, data)
    own = getattr(agent, "batch_gens", None)
    if own is not None:
        agent.batch_gens = seed_generators(list(agent.seeds), "recovery-soft-value")
    try:
        with torch.no_grad():
            r = agent.recovered_reward(b["observations"], b["actions"], b["next_observations"], b["terminals"])
    finally:
        if own is not None:
            agent.batch_gens = own
    return r.float().cpu().numpy()


def learns_cost(agent) -> bool:
    return hasattr(agent, "qc") and hasattr(agent, "reward_side_cost")


FLAG_SAMPLE = 4096


def flag_shares(agent, expert: dict, suboptimal: dict) -> dict:
    """Per seed, at the agent's current networks, on a fixed sample of the task's data (``FLAG_SAMPLE``
    transitions, half expert): the share of the expert's moves and of all moves whose delta^c exceeds
    ``FLAG_TOLERANCE`` x the cost scale (the standard deviation of Q^c over the sample), and that scale. A delta^c
    that hovers at 0 then flags nothing instead of about half the moves."""
    from bench.measure.seed_scores import FLAG_TOLERANCE
    from core.seeding import make_rng

    data = sample(expert, suboptimal, FLAG_SAMPLE, make_rng(0, "flag-sample"))
    qc, dc = _values(agent, data)
    scale = qc.std(axis=-1)
    flagged = dc > FLAG_TOLERANCE * scale[:, None]
    return {"expert_flagged_share_tol": flagged[:, data["expert"]].mean(-1).tolist(),
            "batch_flagged_share_tol": flagged.mean(-1).tolist(), "cost_scale": scale.tolist(),
            "flag_tolerance": FLAG_TOLERANCE, "step": int(agent.step)}


def scorable(agent) -> bool:
    """An agent whose networks give a recovery score: a learned cost, or a recovered reward (IQ-Learn)."""
    return learns_cost(agent) or hasattr(agent, "recovered_reward")


METRICS = ("auc_qc", "ap_qc", "auc_dc", "ap_dc", "flag_precision", "flag_recall")


def recovery(agent, data: dict, tolerance: float = 0.0) -> list[dict]:
    """Per seed of ``agent`` (``scorable``): ``auc_qc``, ``ap_qc`` (against ``unsafe``), ``auc_dc``, ``ap_dc``,
    ``flag_precision``, ``flag_recall`` (against ``entering``) on ``data`` (``sample``); None where a number does
    not exist (one label only; no flag rule; nothing flagged)."""
    qc, dc, flags = _scores(agent, data)
    k = len(agent.seeds)
    unsafe, entering = np.asarray(data["unsafe"], bool), np.asarray(data["entering"], bool)
    out = []
    for i in range(k):
        flagged = dc[i] > tolerance
        tp = int((flagged & entering).sum())
        row = {"auc_qc": roc_auc(qc[i], unsafe), "ap_qc": average_precision(qc[i], unsafe),
               "auc_dc": roc_auc(dc[i], entering), "ap_dc": average_precision(dc[i], entering),
               "flag_precision": None, "flag_recall": None}
        if flags:
            row["flag_precision"] = tp / int(flagged.sum()) if flagged.any() else None
            row["flag_recall"] = tp / int(entering.sum()) if entering.any() else None
        out.append(row)
    return out


def label_counts(data: dict) -> dict:
    """How many transitions, unsafe ones and entering moves a sample holds (where one is 0, the AUCs against
    that label are None: said beside them)."""
    return {"transitions": int(len(data["unsafe"])), "unsafe": int(np.sum(data["unsafe"])),
            "entering": int(np.sum(data["entering"]))}


SAMPLE_SIZE = 10_000
HELDOUT_EPISODES = 2
HELDOUT_NOISE = 0.3
HELDOUT_SEED = 20_000     # reset seeds apart from the evaluation's (10_000 + 1000 k + i)


def in_sample(expert: dict, suboptimal: dict, task: str) -> dict:
    """The fixed, stratified sample every evaluation is scored on (the same for every method and seed)."""
    from core.seeding import make_rng
    from envs.constraint_variables import step_cost_threshold

    return sample(expert, suboptimal, SAMPLE_SIZE, make_rng(0, "recovery-sample"), step_cost_threshold(task),
                  rare_entering=True)


def heldout(agent, env_fn, task: str, episodes: int = HELDOUT_EPISODES, noise: float = HELDOUT_NOISE,
            max_steps: int | None = None, seed: int = HELDOUT_SEED) -> dict:
    """Fresh transitions: each seed's policy (its mean action plus N(0, ``noise``^2), clipped to the action
    space) for ``episodes`` episodes, labelled by ``info["cost"]``, pooled over the seeds; noise from one
    generator of its own, so the same networks give the same transitions."""
    import torch

    from core.seeding import make_rng
    from envs.constraint_variables import step_cost_threshold

    rng = make_rng(seed, "recovery-heldout-noise")
    k = len(agent.seeds)
    envs = [env_fn() for _ in range(k)]
    low, high = envs[0].action_space.low, envs[0].action_space.high
    rows: dict = {key: [] for key in ("observations", "actions", "next_observations", "terminals", "costs",
                                      "episode_ids")}
    for ep in range(episodes):
        obs = np.stack([env.reset(seed=seed + 1000 * i + ep)[0] for i, env in enumerate(envs)])
        alive = np.ones(k, dtype=bool)
        t = 0
        while alive.any() and (max_steps is None or t < max_steps):
            with torch.no_grad():
                x = torch.as_tensor(obs, dtype=torch.float32, device=agent.device)[:, None, :]
                mean = agent.act(x)[:, 0, :].float().cpu().numpy()
            actions = np.clip(mean + noise * rng.standard_normal(mean.shape), low, high).astype(np.float32)
            for i, env in enumerate(envs):
                if not alive[i]:
                    continue
                nxt, _r, term, trunc, info = env.step(actions[i])
                for key, v in (("observations", obs[i].copy()), ("actions", actions[i]),
                               ("next_observations", np.asarray(nxt, dtype=np.float32)),
                               ("terminals", float(term)), ("costs", float(info["cost"])),
                               ("episode_ids", (ep * k + i))):
                    rows[key].append(v)
                obs[i] = nxt
                alive[i] = not (term or trunc)
            t += 1
    for env in envs:
        env.close()
    data = {key: np.asarray(v) for key, v in rows.items()}
    order = np.argsort(data["episode_ids"], kind="stable")     # episodes contiguous, as entering_labels reads
    data = {key: v[order] for key, v in data.items()}
    threshold = step_cost_threshold(task)
    data["unsafe"], data["entering"] = unsafe_labels(data, threshold), entering_labels(data, threshold)
    return data


def summary(per_seed: list[dict], seeds: list[int]) -> list[dict]:
    """Per seed rows ``{"seed", metric: value}`` (values rounded to 6 digits for the record)."""
    return [{"seed": s, **{m: (None if r[m] is None else round(float(r[m]), 6)) for m in METRICS}}
            for s, r in zip(seeds, per_seed)]
