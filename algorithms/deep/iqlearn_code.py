"""Offline IQ-Learn as its code writes it (Div99/IQ-Learn ``iq_learn/``: ``iq.py``'s ``iq_loss`` with
``method.loss=value_expert method.chi=True``, ``train_iq.py``'s ``iq_update`` with ``offline=True``, the ``sac``
agent and ``env/cheetah.yaml``'s ``train.use_target=True``): ``IQLearn``'s losses with the code's choices as fields,
so that each can be measured alone; with both at version 1's values this is ``IQLearn`` update for update.

- ``next_value="target"``: V(s') in r_hat = Q(s, a) - gamma (1 - done) V(s') from the target critic and a fresh
  policy sample, no gradient (``get_targetV`` under ``use_target``); "average": version 1's mean of the online and
  the target soft values;
- ``lr_schedule="constant"``: Adam at a constant 3e-4 on the critic and the actor (the code has no schedule);
  "linear": version 1's decay to 0 over ``total_steps``.

The temperature stays fixed at the code's ``init_temp`` 1e-2 (``learn_temp: false``); the chi-square term and the
value term read expert transitions only, and so does the actor (``offline``: ``obs = expert_batch[0]``). What
remains ours (the actor's log-std clip, the initialisation) is in DEVIATIONS.md. ``_update`` restates
``IQLearn``'s rather than hooking into ``iqlearn.py``, whose records an edit would stale (``core.code_hash``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from algorithms.deep.common import OfflineData, soft_update
from algorithms.deep.iqlearn import IQLearn, IQLearnConfig, iq_loss

NEXT_VALUES = ("target", "average")
LR_SCHEDULES = ("constant", "linear")


@dataclass(frozen=True)
class IQLearnCodeConfig(IQLearnConfig):
    next_value: str = "target"
    lr_schedule: str = "constant"

    def __post_init__(self):
        for name, allowed in (("next_value", NEXT_VALUES), ("lr_schedule", LR_SCHEDULES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}: use one of {', '.join(map(repr, allowed))}")


class IQLearnCode(IQLearn):
    name = "iqlearn"

    def __init__(self, config: IQLearnCodeConfig, obs_dim: int, act_dim: int, seeds: list[int],
                 device: torch.device):
        super().__init__(config, obs_dim, act_dim, seeds, device)
        if config.lr_schedule == "constant":
            self.schedulers = [torch.optim.lr_scheduler.LambdaLR(o, lambda step: 1.0)
                               for o in (self.q_opt, self.pi_opt)]

    def next_soft_value(self, next_obs: torch.Tensor) -> torch.Tensor:
        """V(s') of r_hat: the target critic's soft value (no gradient), or version 1's average."""
        with torch.no_grad():
            target = self.soft_value(self.q_target, next_obs)
        if self.cfg.next_value == "target":
            return target
        return 0.5 * (self.soft_value(self.q, next_obs) + target)

    def _update(self, data: OfflineData) -> dict:
        cfg = self.cfg
        e = data.sample("expert", cfg.batch_size, self.batch_gens)
        obs, act = e["observations"], e["actions"]
        if cfg.next_value == "target":
            v = self.soft_value(self.q, obs)        # the code's order: V(s), then V(s') (``iq_update_critic``)
            v_next = self.next_soft_value(e["next_observations"])
        else:                                       # version 1's order of draws
            with torch.no_grad():
                v_next_target = self.soft_value(self.q_target, e["next_observations"])
            v = self.soft_value(self.q, obs)
            v_next = 0.5 * (self.soft_value(self.q, e["next_observations"]) + v_next_target)
        loss = iq_loss(self.q(obs, act), v, v_next, e["terminals"], cfg.gamma, cfg.alpha)
        self.q_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.q_opt.step()
        a, logp = self.actor.sample(obs, self.batch_gens)
        pi_loss = (cfg.temperature * logp - self.q(obs, a)).mean(-1).sum()
        self.pi_opt.zero_grad(set_to_none=True)
        pi_loss.backward()
        self.pi_opt.step()
        soft_update(self.q_target, self.q, cfg.tau)
        for s in self.schedulers:
            s.step()
        self.step += 1
        return {"iq_loss": loss.item() / len(self.seeds), "actor_loss": pi_loss.item() / len(self.seeds)}


# version 1's choices (``IQLearn`` under ``IQLearnConfig``)
IQLEARN_V1 = IQLearnCodeConfig(next_value="average", lr_schedule="linear")
