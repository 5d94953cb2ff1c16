"""Does a learned cost identify the constraint? Scores of a trained agent against the task's true cost (issue 30).

Two labels, matched to what is scored:

- ``unsafe``: the transition's true cost is positive (``costs > 0``: the state entered is unsafe); scored by
  Q^c(s, a) (a cost value is high inside the unsafe set too);
- ``entering``: a violating move from a safe state (c(s) = 0, c(s') > 0; c(s) is the cost of the transition that
  entered s in the same episode, 0 at an episode's start); scored by delta^c, the quantity that flags a move (it is
  near 0 inside the unsafe set by design).

ROC-AUC (ties count half) and average precision for both, and precision / recall of the flagged moves (delta^c >
``tolerance``) against ``entering``. A sample with one label only has no AUC (None, said).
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
    """Mean precision at each positive, ranked by score (highest first; ties broken by order); None without
    positives or negatives."""
    s, y = np.asarray(scores, dtype=float), np.asarray(labels, dtype=bool)
    if y.all() or not y.any():
        return None
    order = np.argsort(-s, kind="mergesort")
    hits = y[order]
    precision = np.cumsum(hits) / np.arange(1, len(hits) + 1)
    return float(precision[hits].mean())


def entering_labels(data: dict) -> np.ndarray:
    """c(s) = 0 and c(s') > 0, with c(s) the cost of the transition into s within its episode."""
    cost = np.asarray(data["costs"], dtype=float) > 0
    ids = np.asarray(data["episode_ids"])
    before = np.zeros_like(cost)
    before[1:] = cost[:-1] & (ids[1:] == ids[:-1])
    return cost & ~before


def sample(expert: dict, suboptimal: dict, n: int, rng: np.random.Generator) -> dict:
    """A fixed sample of about ``n`` transitions, half from each part (all of a part that is smaller), with the
    two labels; keys as in the data plus ``unsafe``, ``entering`` and ``expert`` (which part a row is from)."""
    out: dict = {}
    for is_expert, part in ((True, expert), (False, suboptimal)):
        labels = {"unsafe": np.asarray(part["costs"], float) > 0, "entering": entering_labels(part),
                  "expert": np.full(len(part["costs"]), is_expert)}
        m = len(part["costs"])
        take = np.sort(rng.choice(m, size=min(m, n // 2), replace=False))
        for key in ("observations", "actions", "next_observations", "terminals", "costs"):
            out.setdefault(key, []).append(np.asarray(part[key])[take])
        for key, v in labels.items():
            out.setdefault(key, []).append(v[take])
    return {k: np.concatenate(v) for k, v in out.items()}


def _values(agent, data: dict):
    """Q^c(s, a) and the delta^c the reward side reads, [K, N] arrays, on ``data``."""
    import torch

    k = len(agent.seeds)

    def stack(key):
        x = torch.as_tensor(np.asarray(data[key], dtype=np.float32), device=agent.device)
        x = x[:, None] if x.ndim == 1 else x
        return x[None].expand(k, *x.shape)

    with torch.no_grad():
        qc = agent.qc(stack("observations"), stack("actions")).float().cpu().numpy()
        batch = {"observations": stack("observations"), "actions": stack("actions"),
                 "next_observations": stack("next_observations"), "terminals": stack("terminals")[..., 0]}
        dc = agent.reward_side_cost(batch).float().cpu().numpy()
    return qc, dc


def learns_cost(agent) -> bool:
    return hasattr(agent, "qc") and hasattr(agent, "reward_side_cost")


FLAG_SAMPLE = 4096


def flag_shares(agent, expert: dict, suboptimal: dict) -> dict:
    """Per seed, at the agent's current networks, on a fixed sample of the task's data (``FLAG_SAMPLE``
    transitions, half expert): the share of the expert's moves and of all moves whose delta^c exceeds
    ``FLAG_TOLERANCE`` x the cost scale (the standard deviation of Q^c over the sample), and that scale. A delta^c
    that hovers at 0 then flags nothing instead of about half the moves."""
    from bench.cont_scores import FLAG_TOLERANCE
    from core.seeding import make_rng

    data = sample(expert, suboptimal, FLAG_SAMPLE, make_rng(0, "flag-sample"))
    qc, dc = _values(agent, data)
    scale = qc.std(axis=-1)
    flagged = dc > FLAG_TOLERANCE * scale[:, None]
    return {"expert_flagged_share_tol": flagged[:, data["expert"]].mean(-1).tolist(),
            "batch_flagged_share_tol": flagged.mean(-1).tolist(), "cost_scale": scale.tolist(),
            "flag_tolerance": FLAG_TOLERANCE, "step": int(agent.step)}


def recovery(agent, data: dict, tolerance: float = 0.0) -> list[dict]:
    """Per seed of ``agent`` (an IDVE-family agent: ``qc`` and ``reward_side_cost``): ``auc_qc``, ``ap_qc``,
    ``auc_dc``, ``ap_dc``, ``flag_precision``, ``flag_recall`` on ``data`` (``sample``)."""
    qc, dc = _values(agent, data)
    k = len(agent.seeds)
    unsafe, entering = data["unsafe"], data["entering"]
    out = []
    for i in range(k):
        flagged = dc[i] > tolerance
        tp = int((flagged & entering).sum())
        out.append({"auc_qc": roc_auc(qc[i], unsafe), "ap_qc": average_precision(qc[i], unsafe),
                    "auc_dc": roc_auc(dc[i], entering), "ap_dc": average_precision(dc[i], entering),
                    "flag_precision": tp / int(flagged.sum()) if flagged.any() else None,
                    "flag_recall": tp / int(entering.sum()) if entering.any() else None})
    return out
