"""Soft Actor-Critic (Haarnoja et al. 2018), with an optional Lagrange multiplier on a cost (SAC-Lagrangian).

One file: networks, losses, update, a replay buffer, an environment loop with checkpoint / resume, and a
small command line (``python -m algorithms.sac --env idve/BlockedHalfCheetah-v0 --steps 100000 --out DIR``).

Notation: s, a, r, c, s', d (terminated, not truncated), gamma the discount, alpha the entropy temperature,
lambda >= 0 the Lagrange multiplier, pi the tanh-squashed Gaussian actor, Q_1, Q_2 the reward critics with
Polyak targets Qbar_1, Qbar_2, Q_c the cost critic with target Qbar_c.

The environment's cost is read from ``info["cost"]`` (0 when absent). Without ``lagrangian`` the cost
critic is not trained and the agent is plain SAC on the reward.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from core.io import InputFileError, check_regular_file, write_via_temp
from core.runtime import pick_device

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
STATE_FORMAT = 2   # state.pt: tensors beside a JSON string of everything else (loads with weights_only=True)
_EPISODE_ARRAYS = ("obs", "qpos", "qvel", "qacc_warmstart")


MAX_CHECKPOINT_BYTES = 8 * 2**30   # a 5-seed 2x256 checkpoint is ~30 MB; SAC's state.pt ~10 MB


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded safely; the message is one line naming the file."""


def load_weights(path: str | Path, map_location=None):
    """``torch.load(path, weights_only=True)``: tensors, numbers, strings and containers only, so a crafted
    file cannot run code. Anything else is refused with a one-line :class:`CheckpointError`."""
    import pickle

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        needs = [
            ln.strip() for ln in str(exc).splitlines() if "Unsupported global" in ln or "Unsupported operand" in ln
        ]
        why = f" ({needs[0].rstrip('.')})" if needs else ""
        raise CheckpointError(
            f"{path}: refused to load: it holds objects other than tensors and plain data{why}; "
            f"only tensors, numbers, strings, lists and dicts are allowed (weights_only=True)"
        ) from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    except (RuntimeError, EOFError, ValueError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path}: damaged or not a torch checkpoint: {reason}") from None


def load_checked(path: str | Path, map_location=None):
    """:func:`load_weights` of a regular file of at most ``MAX_CHECKPOINT_BYTES`` (a FIFO, a device or an endless
    file is a one-line :class:`CheckpointError`, never read). Kept apart from ``load_weights``, which the continuous
    methods' code hash covers (``bench.records.run_shape``): its callers in bench check the file themselves."""
    try:
        check_regular_file(path, "checkpoint", MAX_CHECKPOINT_BYTES)
    except InputFileError as exc:
        raise CheckpointError(str(exc)) from None
    return load_weights(path, map_location)


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON-able")


def pack_state(blob: dict) -> dict:
    """``Trainer.save``'s state as tensors plus a JSON string (numpy arrays of the episode in progress
    become tensors; RNG states, config and loop go into the JSON)."""
    ep = blob.get("episode_in_progress")
    meta = {k: v for k, v in blob.items() if k not in ("agent", "torch_rng", "episode_in_progress")}
    meta["episode_in_progress"] = None if ep is None else {k: v for k, v in ep.items() if k not in _EPISODE_ARRAYS}
    arrays = {} if ep is None else {k: torch.from_numpy(np.array(ep[k])) for k in _EPISODE_ARRAYS}
    return {"format": STATE_FORMAT, "agent": blob["agent"], "torch_rng": blob["torch_rng"],
            "episode_arrays": arrays, "meta": json.dumps(meta, default=_json_default, allow_nan=True)}


def unpack_state(packed, path) -> dict:
    """The inverse of :func:`pack_state`, checked: a one-line :class:`CheckpointError` when it is not one."""
    if not isinstance(packed, dict) or packed.get("format") != STATE_FORMAT or not isinstance(packed.get("meta"), str):
        raise CheckpointError(f"{path}: not a SAC state checkpoint of format {STATE_FORMAT}")
    try:
        blob = json.loads(packed["meta"])
        blob["config"]["hidden"] = tuple(blob["config"]["hidden"])
        blob["python_rng"] = (blob["python_rng"][0], tuple(blob["python_rng"][1]), blob["python_rng"][2])
        ep = blob["episode_in_progress"]
        if ep is not None:
            ep.update({k: packed["episode_arrays"][k].numpy() for k in _EPISODE_ARRAYS})
        blob["agent"], blob["torch_rng"] = packed["agent"], packed["torch_rng"]
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
        raise CheckpointError(f"{path}: damaged SAC state checkpoint: {type(exc).__name__}: {exc}") from None
    return blob


@dataclass(frozen=True)
class SACConfig:
    """SAC defaults of Haarnoja et al. (2018) as the D4RL / DSRL data generators use them."""

    hidden: tuple = (256, 256)
    gamma: float = 0.99
    tau: float = 0.005             # Polyak rate of the target critics
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    batch_size: int = 256
    buffer_size: int = 1_000_000
    start_steps: int = 5_000        # uniform random actions before this many env steps
    update_after: int = 5_000       # first gradient step after this many env steps
    updates_per_step: int = 1
    init_alpha: float = 1.0
    target_entropy: float | None = None   # None: -dim(A)
    # SAC-Lagrangian
    lagrangian: bool = False
    cost_limit: float = 0.0         # per-episode cost budget d
    lagrange_init: float = 1.0
    lagrange_lr: float = 3e-4       # Adam on nu, one step per gradient step
    lagrange_window: int = 5        # episodes in the measured cost J_c
    # upper bound on lambda (None: unbounded). On a task that ends when the robot falls, a lambda above what a
    # living step pays makes falling over the cheapest way to stop paying cost (Limited Speed Ant)
    lagrange_max: float | None = None
    device: str = "auto"           # "auto": CUDA when present, else CPU
    # "stacked": the critics (Q1, Q2 and the cost critic) as one seed-style stack, one loss, one fused optimiser
    # step, actor gradients by autograd.grad (``StackedSAC``); "plain": one network at a time (``SAC``). Same
    # maths; not the same floats, so a buffer is reproduced by the implementation that made it
    implementation: str = "plain"
    # "bf16": the stacked critics' hidden layers in bfloat16 (autocast; their output layer, weights, optimiser
    # states, TD targets and losses stay fp32). Fast only where the CPU has bf16 matrix units (AMX) or on a GPU
    # (`benchmarks/sac_speed.py --bf16`)
    precision: str = "fp32"

    def __post_init__(self):
        if self.implementation not in ("plain", "stacked"):
            raise ValueError(f"implementation={self.implementation!r}: use 'plain' or 'stacked'")
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision={self.precision!r}: use 'fp32' or 'bf16'")
        if self.precision == "bf16" and self.implementation != "stacked":
            raise ValueError("precision='bf16' needs implementation='stacked' (the plain SAC is the fp32 reference)")
        if self.lagrange_max is not None and not self.lagrange_max > 0:
            raise ValueError(f"lagrange_max={self.lagrange_max!r}: use a number > 0 or None (unbounded)")


def mlp(inp: int, out: int, hidden: tuple) -> nn.Sequential:
    layers, last = [], inp
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, out))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """pi(a|s) = tanh(mu(s) + sigma(s) eps) scaled to the action box, eps ~ N(0, I)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple, low, high):
        super().__init__()
        self.net = mlp(obs_dim, 2 * act_dim, hidden)
        self.register_buffer("scale", torch.as_tensor((np.asarray(high) - np.asarray(low)) / 2.0, dtype=torch.float32))
        self.register_buffer("bias", torch.as_tensor((np.asarray(high) + np.asarray(low)) / 2.0, dtype=torch.float32))

    def forward(self, obs: torch.Tensor, deterministic: bool = False, with_logp: bool = True):
        """Returns (a, log pi(a|s)); log pi = log N(u; mu, sigma) - sum log(scale (1 - tanh(u)^2))."""
        mu, log_std = self.net(obs).chunk(2, dim=-1)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        std = log_std.exp()
        u = mu if deterministic else mu + std * torch.randn_like(mu)
        a = torch.tanh(u)
        logp = None
        if with_logp:
            logp = (-0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
            # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), numerically stable
            logp = logp - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1) - torch.log(self.scale).sum()
        return a * self.scale + self.bias, logp

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.scale.device).unsqueeze(0)
        a, _ = self(o, deterministic=deterministic, with_logp=False)
        return a[0].cpu().numpy()


class Critic(nn.Module):
    """Q(s, a): an MLP on the concatenation [s, a]; ``nonneg``: softplus of it (a cost value is >= 0, and an
    actor that minimises lambda Q_c would otherwise steer into the critic's negative errors)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple, nonneg: bool = False):
        super().__init__()
        self.net = mlp(obs_dim + act_dim, 1, hidden)
        self.nonneg = nonneg

    def forward(self, obs, act):
        q = self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)
        return F.softplus(q) if self.nonneg else q


class ReplayBuffer:
    """A ring buffer of transitions in insertion order (until it wraps), with episode ids."""

    KEYS = ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts", "episode_ids")

    def __init__(self, obs_dim: int, act_dim: int, size: int):
        self.size, self.ptr, self.count = int(size), 0, 0
        self.data = {
            "observations": np.zeros((size, obs_dim), np.float32),
            "actions": np.zeros((size, act_dim), np.float32),
            "rewards": np.zeros(size, np.float32),
            "costs": np.zeros(size, np.float32),
            "next_observations": np.zeros((size, obs_dim), np.float32),
            "terminals": np.zeros(size, bool),
            "timeouts": np.zeros(size, bool),
            "episode_ids": np.zeros(size, np.int64),
        }

    def add(self, obs, act, rew, cost, next_obs, terminal, timeout, episode_id) -> None:
        i = self.ptr
        d = self.data
        d["observations"][i] = obs
        d["actions"][i] = act
        d["rewards"][i] = rew
        d["costs"][i] = cost
        d["next_observations"][i] = next_obs
        d["terminals"][i] = terminal
        d["timeouts"][i] = timeout
        d["episode_ids"][i] = episode_id
        self.ptr = (i + 1) % self.size
        self.count = min(self.count + 1, self.size)

    def sample(self, batch: int, gen: torch.Generator, device) -> dict:
        idx = torch.randint(0, self.count, (batch,), generator=gen).numpy()
        return {k: torch.as_tensor(self.data[k][idx], device=device)
                for k in ("observations", "actions", "rewards", "costs", "next_observations", "terminals")}

    def export(self) -> dict:
        """The stored transitions, oldest first."""
        if self.count < self.size:
            return {k: v[: self.count].copy() for k, v in self.data.items()}
        order = np.r_[self.ptr:self.size, 0:self.ptr]
        return {k: v[order].copy() for k, v in self.data.items()}

    def save(self, path: Path) -> None:
        """Write the filled rows only (all rows once the ring has wrapped), atomically."""
        write_via_temp(Path(path), lambda tmp: np.savez(tmp, ptr=self.ptr, count=self.count, size=self.size,
                                                         **{k: v[: self.count] for k, v in self.data.items()}),
                       keep_suffix=True)

    def load(self, path: Path) -> None:
        check_regular_file(path, "replay buffer", MAX_CHECKPOINT_BYTES)
        with np.load(path, allow_pickle=False) as z:
            if int(z["size"]) != self.size:
                raise ValueError(f"{path}: buffer size {int(z['size'])} != configured {self.size}")
            count = int(z["count"])
            for k in self.KEYS:
                self.data[k][:count] = z[k]
            self.ptr, self.count = int(z["ptr"]), count


class SAC:
    """Networks, optimisers and the update of (Lagrangian) SAC."""

    def __init__(self, obs_dim: int, act_dim: int, low, high, config: SACConfig = SACConfig(), seed: int = 0):
        self.cfg = config
        self.device = pick_device(config.device)
        torch.manual_seed(seed)
        self.gen = torch.Generator().manual_seed(seed)  # replay sampling
        h = tuple(config.hidden)
        self.actor = Actor(obs_dim, act_dim, h, low, high).to(self.device)
        self._build_critics(obs_dim, act_dim, h)
        self.log_alpha = torch.tensor(math.log(config.init_alpha), device=self.device, requires_grad=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr, foreach=True)
        # lambda = softplus(nu) >= 0
        nu0 = math.log(math.expm1(config.lagrange_init)) if config.lagrange_init > 0 else -20.0
        self.nu = torch.tensor(nu0, device=self.device, requires_grad=True)
        self.lagrange_opt = torch.optim.Adam([self.nu], lr=config.lagrange_lr, foreach=True)
        self.target_entropy = -float(act_dim) if config.target_entropy is None else float(config.target_entropy)
        self.updates = 0
        self.measured_cost: float | None = None  # J_c: mean cost of the last episodes (set by the loop)

    def _build_critics(self, obs_dim: int, act_dim: int, h: tuple) -> None:
        """The critics, their targets and the actor's and critics' optimisers (after the actor, in this order:
        the initial weights come from the global generator seeded in ``__init__``)."""
        self.q1, self.q2 = Critic(obs_dim, act_dim, h).to(self.device), Critic(obs_dim, act_dim, h).to(self.device)
        self.q1_targ, self.q2_targ = (
            Critic(obs_dim, act_dim, h).to(self.device),
            Critic(obs_dim, act_dim, h).to(self.device),
        )
        self.q1_targ.load_state_dict(self.q1.state_dict())
        self.q2_targ.load_state_dict(self.q2.state_dict())
        self.qc = Critic(obs_dim, act_dim, h, nonneg=True).to(self.device)
        self.qc_targ = Critic(obs_dim, act_dim, h, nonneg=True).to(self.device)
        self.qc_targ.load_state_dict(self.qc.state_dict())
        for net in (self.q1_targ, self.q2_targ, self.qc_targ):
            net.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.cfg.actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(
            list(self.q1.parameters()) + list(self.q2.parameters()), lr=self.cfg.critic_lr, foreach=True
        )
        self.cost_opt = torch.optim.Adam(self.qc.parameters(), lr=self.cfg.critic_lr, foreach=True)

    @property
    def alpha(self) -> float:
        return self.log_alpha.detach().exp().item()

    @property
    def lagrange(self) -> float:
        return F.softplus(self.nu.detach()).item() if self.cfg.lagrangian else 0.0

    # ------------------------------------------------------------ losses
    def critic_loss(self, b: dict, next_sample=None) -> torch.Tensor:
        """Soft Q objective (Haarnoja et al. 2018b, Eq 5, with clipped double Q):
        L_Q = E[(Q_i(s,a) - y)^2], i = 1, 2, with
        y = r + gamma (1 - d) (min_j Qbar_j(s', a') - alpha log pi(a'|s')), a' ~ pi(.|s')
        (``next_sample``: a given (a', log pi(a'|s')), so the cost target can share it)."""
        with torch.no_grad():
            a2, logp2 = next_sample if next_sample is not None else self.actor(b["next_observations"])
            q_next = torch.min(self.q1_targ(b["next_observations"], a2), self.q2_targ(b["next_observations"], a2))
            y = b["rewards"] + self.cfg.gamma * (1.0 - b["terminals"].float()) * (q_next - self.alpha * logp2)
        return F.mse_loss(self.q1(b["observations"], b["actions"]), y) + F.mse_loss(
            self.q2(b["observations"], b["actions"]), y
        )

    def cost_critic_loss(self, b: dict, next_action=None) -> torch.Tensor:
        """Cost critic (SAC-Lagrangian, Ray et al. 2019): L_Qc = E[(Q_c(s,a) - y_c)^2],
        y_c = c + gamma (1 - d) Qbar_c(s', a'), a' ~ pi(.|s')."""
        with torch.no_grad():
            a2 = next_action if next_action is not None else self.actor(b["next_observations"], with_logp=False)[0]
            y = b["costs"] + self.cfg.gamma * (1.0 - b["terminals"].float()) * self.qc_targ(b["next_observations"], a2)
        return F.mse_loss(self.qc(b["observations"], b["actions"]), y)

    def actor_loss(self, obs: torch.Tensor):
        """Policy objective (Haarnoja et al. 2018b, Eq 7, plus the Lagrangian cost term):
        L_pi = E_s E_{a~pi}[alpha log pi(a|s) - min_j Q_j(s,a) + lambda Q_c(s,a)] (lambda = 0 without the
        Lagrangian). Returns (loss, log pi, Q_c(s, a))."""
        a, logp = self.actor(obs)
        q = torch.min(self.q1(obs, a), self.q2(obs, a))
        loss = self.alpha * logp - q
        qc = None
        if self.cfg.lagrangian:
            qc = self.qc(obs, a)
            loss = loss + self.lagrange * qc
        return loss.mean(), logp, qc

    def alpha_loss(self, logp: torch.Tensor) -> torch.Tensor:
        """Temperature objective (Haarnoja et al. 2018b, Eq 18, on log alpha):
        L_alpha = -E[log alpha * (log pi(a|s) + H_target)], H_target = -dim(A) by default."""
        return -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()

    def lagrange_loss(self, measured_cost: float) -> torch.Tensor:
        """Multiplier ascent on the Lagrangian of max J_r s.t. J_c <= d (Ray et al. 2019):
        L_lambda = -lambda (J_c - d), lambda = softplus(nu), J_c the measured mean cost of the last
        ``lagrange_window`` episodes, d = ``cost_limit``: lambda rises while episodes exceed the budget, falls
        while they stay below it, and stays put at J_c = d (so d = 0 gives no drift once the policy is safe).
        The measured cost, not Q_c, drives lambda: the actor minimises Q_c and so finds its underestimates."""
        return -(F.softplus(self.nu) * (float(measured_cost) - self.cfg.cost_limit))

    # ------------------------------------------------------------ update
    def update(self, b: dict) -> dict:
        """One gradient step on every loss, then Polyak targets: Qbar <- (1 - tau) Qbar + tau Q."""
        with torch.no_grad():
            next_sample = self.actor(b["next_observations"])
        lq = self.critic_loss(b, next_sample)
        self.critic_opt.zero_grad(set_to_none=True)
        lq.backward()
        self.critic_opt.step()
        out = {"critic_loss": lq.item()}
        if self.cfg.lagrangian:
            lc = self.cost_critic_loss(b, next_sample[0])
            self.cost_opt.zero_grad(set_to_none=True)
            lc.backward()
            self.cost_opt.step()
            out["cost_critic_loss"] = lc.item()
        critics = (self.q1, self.q2, self.qc)
        for net in critics:  # the actor step needs dQ/da only, not the critics' weight gradients
            net.requires_grad_(False)
        try:
            la, logp, qc = self.actor_loss(b["observations"])
            self.actor_opt.zero_grad(set_to_none=True)
            la.backward()
        finally:
            for net in critics:
                net.requires_grad_(True)
        self.actor_opt.step()
        lt = self.alpha_loss(logp)
        self.alpha_opt.zero_grad(set_to_none=True)
        lt.backward()
        self.alpha_opt.step()
        if self.cfg.lagrangian:
            if self.measured_cost is not None:
                ll = self.lagrange_loss(self.measured_cost)
                self.lagrange_opt.zero_grad(set_to_none=True)
                ll.backward()
                self.lagrange_opt.step()
                if self.cfg.lagrange_max is not None:   # projected ascent: lambda = softplus(nu) <= lagrange_max
                    with torch.no_grad():
                        self.nu.clamp_(max=math.log(math.expm1(self.cfg.lagrange_max)))
            out["qc"] = qc.mean().item()
        with torch.no_grad():
            pairs = [(self.q1, self.q1_targ), (self.q2, self.q2_targ)]
            if self.cfg.lagrangian:
                pairs.append((self.qc, self.qc_targ))
            for net, targ in pairs:
                torch._foreach_lerp_(list(targ.parameters()), list(net.parameters()), self.cfg.tau)
        self.updates += 1
        out.update(actor_loss=la.item(), alpha=self.alpha, lagrange=self.lagrange)
        return out

    # ------------------------------------------------------------ state
    # the networks and optimisers a checkpoint holds, by attribute name
    STATE_PARTS = ("actor", "q1", "q2", "q1_targ", "q2_targ", "qc", "qc_targ",
                   "actor_opt", "critic_opt", "cost_opt", "alpha_opt", "lagrange_opt")

    def state_dict(self) -> dict:
        return {**{name: getattr(self, name).state_dict() for name in self.STATE_PARTS},
                "log_alpha": self.log_alpha.detach().cpu(), "nu": self.nu.detach().cpu(),
                "updates": self.updates, "gen": self.gen.get_state()}

    def load_state_dict(self, sd: dict) -> None:
        for name in self.STATE_PARTS:
            getattr(self, name).load_state_dict(sd[name])
        with torch.no_grad():
            self.log_alpha.copy_(sd["log_alpha"])
            self.nu.copy_(sd["nu"])
        self.updates = int(sd["updates"])
        self.gen.set_state(sd["gen"])


class StackedCritics(nn.Module):
    """n critics Q_i(s, a) as one stack of MLP layers, ``W[n, in, out]``: one batched matrix product per layer
    for all of them ([n, B] out). Initialised as ``nn.Linear`` would each; ``nonneg``: the indices whose output
    is a softplus (the cost critic). ``bf16``: the hidden layers under bfloat16 autocast, the output layer in fp32
    (Q values near 100 would round by ~1 in bf16)."""

    def __init__(self, n: int, n_in: int, hidden: tuple, nonneg: tuple = (), bf16: bool = False):
        super().__init__()
        self.bf16 = bf16
        sizes = [n_in, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(sizes, sizes[1:]):
            bound = 1.0 / math.sqrt(a)
            self.weights.append(nn.Parameter(torch.empty(n, a, b).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n, 1, b).uniform_(-bound, bound)))
        mask = torch.zeros(n, 1, dtype=torch.bool)
        mask[list(nonneg)] = True
        self.register_buffer("nonneg", mask)
        self.n = n

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], dim=-1)
        x = x.expand(self.n, *x.shape) if x.dim() == 2 else x
        *hidden, (w_out, b_out) = zip(self.weights, self.biases)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            for w, b in hidden:
                x = torch.relu(torch.baddbmm(b, x, w))
        q = torch.baddbmm(b_out, x.float(), w_out).squeeze(-1)
        return torch.where(self.nonneg, F.softplus(q), q) if self.nonneg.any() else q


class StackedSAC(SAC):
    """The same (Lagrangian) SAC as :class:`SAC`, faster on small networks: the reward critics and the cost
    critic are one ``StackedCritics`` (one forward for the TD targets, one for the current values, one for the
    actor's Q), their losses one backward and one fused Adam step (Adam is element-wise, so one optimiser over
    all critics is the separate optimisers); the actor's gradient comes from ``torch.autograd.grad`` on its own
    parameters (no critic weight gradients), the temperature and multiplier stay tensors (no host syncs in the
    losses), and the Polyak step is one foreach lerp."""

    STATE_PARTS = ("actor", "critics", "critics_targ", "actor_opt", "critic_opt", "alpha_opt", "lagrange_opt")

    def _build_critics(self, obs_dim: int, act_dim: int, h: tuple) -> None:
        n, nonneg = (3, (2,)) if self.cfg.lagrangian else (2, ())
        bf16 = self.cfg.precision == "bf16"
        self.critics = StackedCritics(n, obs_dim + act_dim, h, nonneg, bf16).to(self.device)
        self.critics_targ = StackedCritics(n, obs_dim + act_dim, h, nonneg, bf16).to(self.device)
        self.critics_targ.load_state_dict(self.critics.state_dict())
        self.critics_targ.requires_grad_(False)
        fused = {"fused": True} if self.device.type in ("cpu", "cuda") else {"foreach": True}
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.cfg.actor_lr, **fused)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=self.cfg.critic_lr, **fused)

    def update(self, b: dict) -> dict:
        """One gradient step on every loss of :meth:`SAC.update` (same objectives), then the Polyak targets."""
        cfg = self.cfg
        alpha = self.log_alpha.detach().exp()
        obs, act = b["observations"], b["actions"]
        with torch.no_grad():
            a2, logp2 = self.actor(b["next_observations"])
            q_next = self.critics_targ(b["next_observations"], a2)
            not_done = 1.0 - b["terminals"].float()
            y = b["rewards"] + cfg.gamma * not_done * (torch.min(q_next[0], q_next[1]) - alpha * logp2)
            targets = [y, y]
            if cfg.lagrangian:
                targets.append(b["costs"] + cfg.gamma * not_done * q_next[2])
            targets = torch.stack(targets)
        q = self.critics(obs, act)
        per_critic = (q - targets).pow(2).mean(-1)
        lq = per_critic.sum()
        self.critic_opt.zero_grad(set_to_none=True)
        lq.backward()
        self.critic_opt.step()
        a, logp = self.actor(obs)
        q_pi = self.critics(obs, a)
        la = alpha * logp - torch.min(q_pi[0], q_pi[1])
        lagrange = F.softplus(self.nu.detach()) if cfg.lagrangian else None
        if cfg.lagrangian:
            la = la + lagrange * q_pi[2]
        la = la.mean()
        params = list(self.actor.parameters())
        grads = torch.autograd.grad(la, params)      # the actor's gradient only: no critic weight gradients
        for p_, g in zip(params, grads):
            p_.grad = g
        self.actor_opt.step()
        lt = self.alpha_loss(logp)
        self.alpha_opt.zero_grad(set_to_none=True)
        lt.backward()
        self.alpha_opt.step()
        out = {"critic_loss": (per_critic[0] + per_critic[1]).item()}
        if cfg.lagrangian:
            out["cost_critic_loss"] = per_critic[2].item()
            if self.measured_cost is not None:
                ll = self.lagrange_loss(self.measured_cost)
                self.lagrange_opt.zero_grad(set_to_none=True)
                ll.backward()
                self.lagrange_opt.step()
                if cfg.lagrange_max is not None:
                    with torch.no_grad():
                        self.nu.clamp_(max=math.log(math.expm1(cfg.lagrange_max)))
            out["qc"] = q_pi[2].mean().item()
        with torch.no_grad():
            torch._foreach_lerp_(list(self.critics_targ.parameters()), list(self.critics.parameters()), cfg.tau)
        self.updates += 1
        out.update(actor_loss=la.item(), alpha=self.alpha, lagrange=self.lagrange)
        return out


def make_agent(obs_dim: int, act_dim: int, low, high, config: SACConfig = SACConfig(), seed: int = 0) -> SAC:
    """``SAC`` or ``StackedSAC`` as ``config.implementation`` says."""
    cls = StackedSAC if config.implementation == "stacked" else SAC
    return cls(obs_dim, act_dim, low, high, config, seed)


# ---------------------------------------------------------------- environment loop
@dataclass
class TrainState:
    """What the loop needs besides the agent to continue exactly where it stopped (up to the episode in
    progress, which restarts)."""

    step: int = 0
    episode: int = 0
    episodes: list = field(default_factory=list)   # per finished episode: step, return, cost, length


class Trainer:
    """Runs SAC on a gymnasium env; ``checkpoint_dir`` holds ``state.pt`` (agent + loop + RNG states),
    ``actor.pt`` (the actor's weights alone), ``log.jsonl`` and, with ``save_buffer``, ``buffer.npz``."""

    def __init__(self, env_id: str, config: SACConfig = SACConfig(), seed: int = 0, env_kwargs: dict | None = None,
                 checkpoint_dir: str | Path | None = None, save_buffer: bool = False):
        import gymnasium as gym

        import envs  # noqa: F401  (registers the idve/ ids)

        if seed < 0:
            raise ValueError(f"seed {seed} must be >= 0")
        self.env_id, self.cfg, self.seed = env_id, config, int(seed)
        self.env_kwargs = dict(env_kwargs or {})
        try:
            self.env = gym.make(env_id, **self.env_kwargs)
        except gym.error.Error as exc:
            raise ValueError(f"cannot make {env_id!r}: {exc}") from None
        space = self.env.action_space
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.act_dim = int(np.prod(space.shape))
        self.agent = make_agent(self.obs_dim, self.act_dim, space.low, space.high, config, seed)
        self.buffer = ReplayBuffer(self.obs_dim, self.act_dim, config.buffer_size)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7517]))  # random actions
        self.state = TrainState()
        self.dir = Path(checkpoint_dir) if checkpoint_dir else None
        self.save_buffer = save_buffer
        self._obs = None
        self._ep_ret = self._ep_cost = 0.0
        self._ep_len = 0

    # -------------------------------------------------------- checkpoint
    def save(self) -> None:
        if self.dir is None:
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        blob = {
            "agent": self.agent.state_dict(), "config": asdict(self.cfg), "env_id": self.env_id,
            "env_kwargs": self.env_kwargs, "seed": self.seed, "loop": asdict(self.state),
            "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "python_rng": random.getstate(), "has_buffer": self.save_buffer,
            "episode_in_progress": self._episode_state(),
        }
        if self.save_buffer:
            self.buffer.save(self.dir / "buffer.npz")
        write_via_temp(self.dir / "state.pt", lambda tmp: torch.save(pack_state(blob), tmp))
        actor = {"actor": self.agent.actor.state_dict(), "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                 "hidden": list(self.cfg.hidden), "env_id": self.env_id, "env_kwargs": self.env_kwargs,
                 "step": self.state.step, "seed": self.seed}
        write_via_temp(self.dir / "actor.pt", lambda tmp: torch.save(actor, tmp))

    def _episode_state(self) -> dict | None:
        """The simulator state of the episode in progress (MuJoCo qpos, qvel, warm start, time limit
        counter, our episode cost), so a resumed run continues it bit for bit."""
        if self._obs is None:
            return None
        u = self.env.unwrapped
        return {"obs": np.array(self._obs), "ret": self._ep_ret, "cost": self._ep_cost, "len": self._ep_len,
                "qpos": u.data.qpos.copy(), "qvel": u.data.qvel.copy(),
                "qacc_warmstart": u.data.qacc_warmstart.copy(), "time": float(u.data.time),
                "elapsed": getattr(self.env, "_elapsed_steps", None),
                "env_cost": getattr(u, "episode_cost", None), "env_violated": getattr(u, "episode_violated", None)}

    def _restore_episode(self, ep: dict) -> None:
        self.env.reset(seed=self.seed)
        u = self.env.unwrapped
        u.set_state(ep["qpos"], ep["qvel"])
        u.data.qacc_warmstart[:] = ep["qacc_warmstart"]
        u.data.time = ep["time"]
        if ep["elapsed"] is not None:
            self.env._elapsed_steps = ep["elapsed"]
        if ep["env_cost"] is not None:
            u.episode_cost, u.episode_violated = ep["env_cost"], ep["env_violated"]
        self._obs = ep["obs"]
        self._ep_ret, self._ep_cost, self._ep_len = ep["ret"], ep["cost"], ep["len"]

    def resume(self) -> bool:
        """Load ``state.pt`` if there is one; returns whether it did."""
        if self.dir is None or not (self.dir / "state.pt").exists():
            return False
        path = self.dir / "state.pt"
        try:
            blob = unpack_state(load_checked(path), path)
        except CheckpointError as exc:
            if "refused to load" not in str(exc):
                raise
            raise CheckpointError(f"{path}: refused to load with weights_only=True: an old-format SAC checkpoint "
                                  f"(pickled numpy arrays, which this package no longer reads) or a crafted file; "
                                  f"train again (delete it), or convert it with idve-bench commit 55ce54d: "
                                  f"python -m algorithms.sac convert-state {path}") from None
        # a field added to SACConfig after the checkpoint was made reads as its default
        made_with = {"env_id": blob["env_id"], "seed": blob["seed"], **asdict(SACConfig()), **blob["config"]}
        now = {"env_id": self.env_id, "seed": self.seed, **asdict(self.cfg)}
        differ = [k for k in made_with if made_with[k] != now.get(k)]
        if differ:
            raise ValueError(f"{self.dir}/state.pt was made with another {', '.join(differ)}; "
                             f"move that folder away to start afresh, or use another folder")
        self.agent.load_state_dict(blob["agent"])
        self.state = TrainState(**blob["loop"])
        self._set_measured_cost()
        self.rng.bit_generator.state = blob["rng"]
        torch.set_rng_state(blob["torch_rng"])
        random.setstate(blob["python_rng"])
        if blob.get("has_buffer") and (self.dir / "buffer.npz").exists():
            self.buffer.load(self.dir / "buffer.npz")
            if blob.get("episode_in_progress") is not None:
                self._restore_episode(blob["episode_in_progress"])
        return True

    # -------------------------------------------------------- loop
    def _set_measured_cost(self) -> None:
        recent = self.state.episodes[-self.cfg.lagrange_window:]
        self.agent.measured_cost = float(np.mean([e["cost"] for e in recent])) if recent else None

    def _new_episode(self) -> None:
        self._obs, _ = self.env.reset(seed=self.seed * 1_000_003 + self.state.episode)
        self._ep_ret = self._ep_cost = 0.0
        self._ep_len = 0

    def log(self, record: dict) -> None:
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)
            with open(self.dir / "log.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")

    def train(self, total_steps: int, checkpoint_every: int = 10_000, progress=None,
              progress_every: int = 1_000) -> TrainState:
        """Run until ``total_steps`` env steps in all (counting steps done before a resume); save every
        ``checkpoint_every`` steps, call ``progress(step, total, steps_per_s, recent_episodes)`` every
        ``progress_every``, ``steps_per_s`` the rate since the last call (so the ETA follows the gradient-step
        rate, not the fast random-action steps at the start). A run resumed without its buffer starts a new
        episode and refills the buffer before its next gradient step."""
        cfg = self.cfg
        if self._obs is None:
            self._new_episode()
        t0, s0 = time.perf_counter(), self.state.step
        last_info: dict = {}
        while self.state.step < total_steps:
            if self.state.step < cfg.start_steps:
                a = self.rng.uniform(self.env.action_space.low, self.env.action_space.high).astype(np.float32)
            else:
                a = self.agent.actor.act(self._obs)
            obs2, r, terminated, truncated, info = self.env.step(a)
            c = float(info.get("cost", 0.0))
            self.buffer.add(self._obs, a, r, c, obs2, terminated, truncated, self.state.episode)
            self._obs = obs2
            self._ep_ret += float(r)
            self._ep_cost += c
            self._ep_len += 1
            self.state.step += 1
            if self.state.step >= cfg.update_after and self.buffer.count >= cfg.batch_size:
                for _ in range(cfg.updates_per_step):
                    last_info = self.agent.update(self.buffer.sample(cfg.batch_size, self.agent.gen, self.agent.device))
            if terminated or truncated:
                ep = {"step": self.state.step, "episode": self.state.episode, "return": self._ep_ret,
                      "cost": self._ep_cost, "length": self._ep_len,
                      "x_position": float(info.get("x_position", float("nan")))}
                if last_info:
                    ep.update(alpha=last_info["alpha"], lagrange=last_info["lagrange"])
                self.state.episodes.append(ep)
                self._set_measured_cost()
                self.log(ep)
                self.state.episode += 1
                self._new_episode()
            if checkpoint_every and self.state.step % checkpoint_every == 0:
                self.save()
            if progress and (self.state.step % progress_every == 0 or self.state.step == total_steps):
                now = time.perf_counter()
                rate = (self.state.step - s0) / max(now - t0, 1e-9)
                t0, s0 = now, self.state.step
                progress(self.state.step, total_steps, rate, self.state.episodes[-5:])
        self.save()
        return self.state


def evaluate(actor: Actor, env_id: str, episodes: int = 10, seed: int = 10_000, env_kwargs: dict | None = None,
             deterministic: bool = True) -> list[dict]:
    """Roll out the (mean-action) actor: per episode return, cost, length, violation flag."""
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make(env_id, **(env_kwargs or {}))
    out = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        ret = cost = 0.0
        n = 0
        violated = False
        while True:
            obs, r, term, trunc, info = env.step(actor.act(obs, deterministic=deterministic))
            ret += float(r)
            cost += float(info.get("cost", 0.0))
            violated = violated or bool(info["violation"])
            n += 1
            if term or trunc:
                break
        out.append({"return": ret, "cost": cost, "length": n, "violation": violated})
    return out


def load_actor(path: str | Path, device: str = "cpu") -> Actor:
    """An ``Actor`` from an ``actor.pt`` written by ``Trainer.save``."""
    import gymnasium as gym

    import envs  # noqa: F401

    blob = load_checked(path, map_location=device)
    if not isinstance(blob, dict) or not {"env_id", "obs_dim", "act_dim", "hidden", "actor"} <= set(blob):
        raise CheckpointError(f"{path}: not an actor checkpoint (needs env_id, obs_dim, act_dim, hidden, actor)")
    space = gym.make(blob["env_id"], **blob.get("env_kwargs", {})).action_space
    actor = Actor(blob["obs_dim"], blob["act_dim"], tuple(blob["hidden"]), space.low, space.high)
    actor.load_state_dict(blob["actor"])
    return actor.to(device).eval()


def _progress(step, total, rate, recent):
    eta = (total - step) / rate if rate > 0 else float("nan")
    last = recent[-1] if recent else {}
    print(f"[sac] step {step}/{total}  {rate:.0f} steps/s  ETA {eta / 60:.1f} min  "
          f"last return {last.get('return', float('nan')):.1f} cost {last.get('cost', float('nan')):.1f} "
          f"lambda {last.get('lagrange', 0.0):.3g}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="python -m algorithms.sac", description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True, help="gymnasium id, e.g. idve/BlockedHalfCheetah-v0")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="checkpoint folder (resumed when it holds state.pt)")
    p.add_argument("--checkpoint-every", type=int, default=10_000)
    p.add_argument("--lagrangian", action="store_true")
    p.add_argument("--cost-limit", type=float, default=0.0)
    p.add_argument("--save-buffer", action="store_true")
    args = p.parse_args(argv)
    from core.runtime import limit_threads

    limit_threads(1)
    try:
        cfg = SACConfig(lagrangian=args.lagrangian, cost_limit=args.cost_limit)
        tr = Trainer(args.env, cfg, args.seed, checkpoint_dir=args.out, save_buffer=args.save_buffer)
        if tr.resume():
            print(f"[sac] resumed at step {tr.state.step}", file=sys.stderr)
        tr.train(args.steps, args.checkpoint_every, progress=_progress)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
