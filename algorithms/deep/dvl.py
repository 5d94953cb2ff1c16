"""f-DVL as the DVL code writes it (Sikchi et al. 2023, "Dual RL", hari-sikchi/DVL ``offline/``), chi-square,
with the flags of its locomotion script (``--f=chi-square --config=configs/mujoco_config.py --sample_random_times=1
--temp=1``): the paper's offline-RL baseline, which ignores costs.

Per update, on one batch and in the code's order (``learner._update_jit``):

1. V: ``alpha max(x + x^2/4, 0) - (1 - alpha) x`` on x = min(Q1', Q2')(s, a) - V(s) over the batch's actions and
   as many uniform random actions (``sample_random_times``), Q' the target critics (``critic.update_v``);
2. the actor: exp(T (min Q' - V)) clipped at 100, V the just-updated one, on a Gaussian whose mean is tanh of the
   network's output and whose log-std is one learnt vector per seed (``policy.NormalTanhPolicy`` with
   ``state_dependent_std=False, tanh_squash_distribution=False``), its learning rate cosine-decayed to 0;
3. the twin critics: Huber(delta = 20) regression on r + gamma (1 - done) V(s'), the new V; then Polyak targets.

Every layer (outputs included) starts orthogonal with gain sqrt(2) (``common.default_init``); V has layer norm,
the critics none. Rewards are scaled x 1000 / (max - min episode return) where the code does it (halfcheetah,
walker2d, hopper: ``train_offline.make_env_and_dataset``), not elsewhere (``reward_scale``; ``registry.dvl_normalises``
applies the rule to each task). What differs from the code is in DEVIATIONS.md (the batches: half expert, half
sub-optimal, as every method of the benchmark reads them).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from algorithms.deep.common import (
    OfflineData,
    StackedAgent,
    StackedLinear,
    StackedMLP,
    StackedValue,
    autocast,
    config_dict,
    make_adam,
    seed_generators,
    soft_update,
)


@dataclass(frozen=True)
class DVLConfig:
    """The DVL code's defaults (``configs/mujoco_config.py`` and the flags of ``train_offline.py``)."""

    loss_alpha: float = 1.0          # --temp: the chi-square value loss's alpha (the locomotion script's 1)
    gamma: float = 0.99
    batch_size: int = 1024           # --batch_size (a profile's batch applies: equal budgets, DEVIATIONS)
    value_lr: float = 3e-4
    critic_lr: float = 3e-4
    actor_lr: float = 3e-4
    tau: float = 0.005
    temperature: float = 3.0         # the actor's exp(temperature * (Q - V))
    awr_clip: float = 100.0
    huber_delta: float = 20.0        # the critics' regression
    sample_random_times: int = 1     # uniform random actions per batch action in the value loss
    hidden: tuple = (256, 256)
    value_layer_norm: bool = True    # config.layernorm (V only)
    double_q: bool = True            # --double
    total_steps: int = 1_000_000     # --max_steps: the actor's cosine decay
    actor_schedule: str = "cosine"   # "cosine" (opt_decay_schedule) or "constant"
    reward_scale: str = "none"       # "return_range": x 1000 / (max - min episode return of the data)
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    precision: str = "fp32"
    fused_adam: bool = False

    def __post_init__(self):
        for name, allowed in (("reward_scale", ("return_range", "none")), ("actor_schedule", ("cosine", "constant"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r}: use one of {', '.join(map(repr, allowed))}")
        if self.sample_random_times < 0:
            raise ValueError(f"sample_random_times={self.sample_random_times}: use 0 or more")
        if self.huber_delta <= 0:
            raise ValueError(f"huber_delta={self.huber_delta}: use a positive number")

    def to_dict(self) -> dict:
        return config_dict(self)


def chi_square_value_loss(q: torch.Tensor, v: torch.Tensor, alpha: float) -> torch.Tensor:
    """The DVL code's V loss (``critic.chi_square_loss``): alpha max(x + x^2/4, 0) - (1 - alpha) x with
    x = Q - V, Q held fixed. Tensors [K, B]; mean over the batch, sum over seeds."""
    x = q.detach() - v
    return (alpha * torch.clamp(x + x * x / 4.0, min=0.0) - (1.0 - alpha) * x).mean(-1).sum()


def huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    """0.5 x^2 for |x| <= delta, 0.5 delta^2 + delta (|x| - delta) beyond (``critic.huber_loss``)."""
    a = x.abs()
    quadratic = torch.clamp(a, max=delta)
    return 0.5 * quadratic * quadratic + delta * (a - quadratic)


def huber_q_loss(q: torch.Tensor, reward: torch.Tensor, terminal: torch.Tensor, v_next: torch.Tensor,
                 gamma: float, delta: float) -> torch.Tensor:
    """The DVL code's critic loss: Huber(delta) of Q(s, a) - (r + gamma (1 - done) V(s')), V(s') held fixed."""
    target = reward + gamma * (1.0 - terminal) * v_next.detach()
    return huber(q - target, delta).mean(-1).sum()


def episode_bounds_returns(part: dict) -> np.ndarray:
    """Episode returns of a part of the data, an episode ending at a terminal or where the next transition does
    not start at this one's next observation (``dataset_utils.split_into_trajectories``' rule)."""
    obs, nxt = part["observations"].cpu().numpy(), part["next_observations"].cpu().numpy()
    rewards = part["rewards"].cpu().double().numpy()
    if rewards.size == 0:
        return rewards
    ends = part["terminals"].cpu().numpy() > 0
    ends[:-1] |= np.linalg.norm(obs[1:] - nxt[:-1], axis=-1) > 1e-6
    ends[-1] = True
    stops = np.flatnonzero(ends) + 1
    return np.add.reduceat(rewards, np.concatenate([[0], stops[:-1]]))


def return_range(data: OfflineData) -> float:
    """max - min episode return over the data (both parts: the dataset the learner reads)."""
    returns = np.concatenate([episode_bounds_returns(data.expert), episode_bounds_returns(data.suboptimal)])
    return float(returns.max() - returns.min()) if returns.size > 1 else 0.0


def dvl_value(k: int, n_in: int, generators, hidden, layer_norm: bool) -> StackedValue:
    """A stacked V or Q whose output layer starts as its hidden ones do (orthogonal, gain sqrt(2))."""
    value = StackedValue(k, n_in, generators, hidden, layer_norm)
    value.net.out = StackedLinear(k, hidden[-1] if hidden else n_in, 1, generators, gain=math.sqrt(2))
    return value


class DVLActor(nn.Module):
    """K Gaussian policies: mean tanh(MLP(s)), one learnt log-std vector (clipped), no squashing of the sample."""

    def __init__(self, k, obs_dim, act_dim, generators, hidden, log_std_range):
        super().__init__()
        self.net = StackedMLP(k, obs_dim, act_dim, generators, hidden, last_gain=math.sqrt(2))
        self.log_std = nn.Parameter(torch.zeros(k, 1, act_dim))
        self.log_std_range = tuple(log_std_range)

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mean = torch.tanh(self.net(obs))
        log_std = self.log_std.clamp(*self.log_std_range)
        return torch.distributions.Normal(mean, log_std.exp()).log_prob(act).sum(-1)

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


def cosine_decay(optimizer: torch.optim.Optimizer, total_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """optax.cosine_decay_schedule(lr, total_steps): lr (1 + cos(pi min(t, T) / T)) / 2."""
    total = max(1, total_steps)
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total)))


def uniform_per_seed(generators: list[torch.Generator], shape: tuple, device) -> torch.Tensor:
    """[K, *shape] uniform draws on [-1, 1), row k from seed k's generator."""
    return torch.stack([torch.rand(shape, generator=g) * 2.0 - 1.0 for g in generators]).to(device)


class DVL(StackedAgent):
    """K seeds of the DVL code's learner trained together (one seed per slice of every parameter tensor)."""

    name = "fdvl"

    def __init__(self, config: DVLConfig, obs_dim: int, act_dim: int, seeds: list[int], device: torch.device):
        self.cfg, self.seeds, self.device = config, list(seeds), device
        k, h = len(self.seeds), config.hidden
        gens = seed_generators(self.seeds, "init")
        self.q1 = dvl_value(k, obs_dim + act_dim, gens, h, False).to(device)
        self.q2 = dvl_value(k, obs_dim + act_dim, gens, h, False).to(device) if config.double_q else None
        self.q1_target = copy.deepcopy(self.q1)
        self.q2_target = copy.deepcopy(self.q2) if config.double_q else None
        self.v = dvl_value(k, obs_dim, gens, h, config.value_layer_norm).to(device)
        self.actor = DVLActor(k, obs_dim, act_dim, gens, h, (config.log_std_min, config.log_std_max)).to(device)
        self.q_opt = make_adam([*self.q1.parameters(), *(self.q2.parameters() if self.q2 is not None else [])],
                               config.critic_lr, config.fused_adam)
        self.v_opt = make_adam(self.v.parameters(), config.value_lr, config.fused_adam)
        self.pi_opt = make_adam(self.actor.parameters(), config.actor_lr, config.fused_adam)
        actor_decay = cosine_decay if config.actor_schedule == "cosine" else (
            lambda opt, _: torch.optim.lr_scheduler.LambdaLR(opt, lambda step: 1.0))
        self.schedulers = [actor_decay(self.pi_opt, config.total_steps)]
        self.batch_gens = seed_generators(self.seeds, "batches")
        self.action_gens = seed_generators(self.seeds, "random_actions")
        self.act_dim = act_dim
        self.step = 0
        self._scale: float | None = None

    # ------------------------------------------------------------------ data
    def reward_scale(self, data: OfflineData) -> float:
        if self.cfg.reward_scale == "none":
            return 1.0
        if self._scale is None:
            spread = return_range(data)
            self._scale = 1000.0 / spread if spread > 0 else 1.0
        return self._scale

    def scaled(self, batch: dict, data: OfflineData) -> dict:
        scale = self.reward_scale(data)
        return batch if scale == 1.0 else {**batch, "rewards": batch["rewards"] * scale}

    # ------------------------------------------------------------------ losses
    def q_target(self, obs, act) -> torch.Tensor:
        if self.q2_target is None:
            return self.q1_target(obs, act)
        return torch.min(self.q1_target(obs, act), self.q2_target(obs, act))

    def value_inputs(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The batch's (s, a) and ``sample_random_times`` copies of s with uniform random actions."""
        obs, act = batch["observations"], batch["actions"]
        times = self.cfg.sample_random_times
        if times == 0:
            return obs, act
        k, b = obs.shape[:2]
        random_act = uniform_per_seed(self.action_gens, (times * b, self.act_dim), obs.device).to(act.dtype)
        return torch.cat([obs, obs.repeat(1, times, 1)], dim=1), torch.cat([act, random_act], dim=1)

    def update_reward(self, batch: dict) -> dict:
        """Steps 1 and 3 (V, then the critics from the new V); the actor's step 2 sits between them in ``update``."""
        return {**self.update_value(batch), **self.update_critics(batch)}

    def update_value(self, batch: dict) -> dict:
        obs, act = self.value_inputs(batch)
        with torch.no_grad():
            q = self.q_target(obs, act)
        loss = chi_square_value_loss(q, self.v(obs), self.cfg.loss_alpha)
        self.v_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.v_opt.step()
        return {"v_loss": loss.item() / len(self.seeds)}

    def update_critics(self, batch: dict) -> dict:
        obs, act = batch["observations"], batch["actions"]
        with torch.no_grad():
            v_next = self.v(batch["next_observations"])
        loss = huber_q_loss(self.q1(obs, act), batch["rewards"], batch["terminals"], v_next, self.cfg.gamma,
                            self.cfg.huber_delta)
        if self.q2 is not None:
            loss = loss + huber_q_loss(self.q2(obs, act), batch["rewards"], batch["terminals"], v_next,
                                       self.cfg.gamma, self.cfg.huber_delta)
        self.q_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.q_opt.step()
        soft_update(self.q1_target, self.q1, self.cfg.tau)
        if self.q2 is not None:
            soft_update(self.q2_target, self.q2, self.cfg.tau)
        return {"q_loss": loss.item() / len(self.seeds)}

    def actor_weight(self, batch: dict) -> torch.Tensor:
        """exp(T (min Q'(s, a) - V(s))) clipped at ``awr_clip``, no gradient (``actor.update``)."""
        with torch.no_grad():
            adv = self.q_target(batch["observations"], batch["actions"]) - self.v(batch["observations"])
            return torch.clamp(torch.exp(self.cfg.temperature * adv), max=self.cfg.awr_clip)

    def update_actor(self, batch: dict, weight: torch.Tensor) -> dict:
        loss = -(weight.detach() * self.actor.log_prob(batch["observations"], batch["actions"])).mean(-1).sum()
        self.pi_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.pi_opt.step()
        return {"actor_loss": loss.item() / len(self.seeds)}

    def update(self, data: OfflineData) -> dict:
        _, batch = data.mixed(self.cfg.batch_size, self.batch_gens)
        batch = self.scaled(batch, data)
        with autocast(self.cfg.precision, self.device):
            out = self.update_value(batch)
            out.update(self.update_actor(batch, self.actor_weight(batch)))
            out.update(self.update_critics(batch))
        self._tick()
        return out

    def _tick(self):
        for s in self.schedulers:
            s.step()
        self.step += 1

    @torch.no_grad()
    def diagnostics(self, data: OfflineData) -> dict:
        """Per seed: ``actor_weight_mass``, the mean actor weight over a fixed sample of the data."""
        k = len(self.seeds)
        both = [data.diagnostic_batch(part, k) for part in ("expert", "suboptimal")]
        batch = {key: torch.cat([b[key] for b in both], dim=1) for key in both[0]}
        return {"actor_weight_mass": self.actor_weight(self.scaled(batch, data)).float().mean(-1).tolist()}

    # ------------------------------------------------------------------ acting / state
    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The mean action (the code evaluates at temperature 0), obs [K, n, obs_dim] -> [K, n, act_dim]."""
        return self.actor.mode(obs)

    def modules(self) -> dict:
        twin = {"q2": self.q2, "q2_target": self.q2_target} if self.q2 is not None else {}
        return {"q1": self.q1, "q1_target": self.q1_target, **twin, "v": self.v, "actor": self.actor}

    def optimizers(self) -> dict:
        return {"q_opt": self.q_opt, "v_opt": self.v_opt, "pi_opt": self.pi_opt}

    def extra_state(self) -> dict:
        return {"action_gens": [g.get_state() for g in self.action_gens]}

    def load_extra_state(self, state: dict) -> None:
        for g, st in zip(self.action_gens, state.get("action_gens", [])):
            g.set_state(st)
