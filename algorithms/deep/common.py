"""Shared pieces of the deep (continuous-control) methods.

Every network is *seed-stacked*: K independent copies (one per seed) live in one tensor per
layer, ``W[K, in, out]``, and a forward pass is one batched matrix product per layer
(``torch.baddbmm``). Losses are summed over the seed dimension, so each copy gets exactly the
gradient it would get alone, and Adam, being element-wise, updates each copy exactly as K separate
optimisers would: K seeds train in one process for about the price of one on small networks.
"""

from __future__ import annotations

import math
from dataclasses import asdict, is_dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from core.seeding import purpose_key

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def randint_per_seed(generators: list[torch.Generator], high: int, n: int, device) -> torch.Tensor:
    """[K, n] indices, row k drawn from seed k's generator: a seed's stream does not depend on how
    many seeds share the process."""
    return torch.stack([torch.randint(0, high, (n,), generator=g) for g in generators]).to(device)


def randn_per_seed(generators: list[torch.Generator], shape: tuple, device) -> torch.Tensor:
    """[K, *shape] standard normals, row k from seed k's generator."""
    return torch.stack([torch.randn(shape, generator=g) for g in generators]).to(device)


def seed_generators(seeds: list[int], purpose: str) -> list[torch.Generator]:
    gens = []
    for s in seeds:
        g = torch.Generator()
        g.manual_seed((int(s) * 1_000_003 + purpose_key(purpose)) % (2 ** 63))
        gens.append(g)
    return gens


class StackedLinear(nn.Module):
    """K independent linear layers: x [K, B, in] -> [K, B, out]."""

    def __init__(self, k: int, n_in: int, n_out: int, generators: list[torch.Generator], gain: float = math.sqrt(2)):
        super().__init__()
        w = torch.empty(k, n_in, n_out)
        for i, g in enumerate(generators):
            # orthogonal init per seed (drawn on CPU from that seed's generator)
            a = torch.randn(max(n_in, n_out), min(n_in, n_out), generator=g)
            q, r = torch.linalg.qr(a)
            q = q * torch.sign(torch.diagonal(r))
            w[i] = gain * (q if n_in >= n_out else q.T)[:n_in, :n_out]
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(torch.zeros(k, 1, n_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class StackedLayerNorm(nn.Module):
    """Layer norm with a separate gain and bias per seed."""

    def __init__(self, k: int, n: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(k, 1, n))
        self.bias = nn.Parameter(torch.zeros(k, 1, n))

    def forward(self, x):
        return torch.nn.functional.layer_norm(x, x.shape[-1:]) * self.weight + self.bias


class StackedMLP(nn.Module):
    """K copies of an MLP (default 2 x 256 ReLU, Appendix A.3); last layer small (gain 0.01, as
    the authors' code); optional layer norm after each hidden layer (f-DVL's value network)."""

    def __init__(self, k: int, n_in: int, n_out: int, generators: list[torch.Generator], hidden=(256, 256),
                 layer_norm: bool = False, last_gain: float = 0.01):
        super().__init__()
        sizes = [n_in, *hidden]
        self.hidden = nn.ModuleList([StackedLinear(k, a, b, generators) for a, b in zip(sizes, sizes[1:])])
        self.norms = nn.ModuleList([StackedLayerNorm(k, b) for b in hidden]) if layer_norm else None
        self.out = StackedLinear(k, sizes[-1], n_out, generators, gain=last_gain)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.hidden):
            x = layer(x)
            if self.norms is not None:
                x = self.norms[i](x)
            x = torch.relu(x)
        return self.out(x)


class StackedValue(nn.Module):
    """V(s) or Q(s, a) as K stacked MLPs with a scalar output: returns [K, B]."""

    def __init__(self, k, n_in, generators, hidden=(256, 256), layer_norm=False, zero_init: bool = False):
        super().__init__()
        self.net = StackedMLP(k, n_in, 1, generators, hidden, layer_norm)
        if zero_init:       # Algorithm 1 line 1: the function starts at exactly 0 (its last layer does)
            with torch.no_grad():
                self.net.out.weight.zero_()

    def forward(self, *xs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat(xs, dim=-1)).squeeze(-1)


class StackedGaussianActor(nn.Module):
    """tanh-squashed Gaussian policy, K copies: ``log_prob(s, a)`` [K, B], ``sample``, ``mode``."""

    def __init__(self, k, obs_dim, act_dim, generators, hidden=(256, 256), log_std_range=(LOG_STD_MIN, LOG_STD_MAX)):
        super().__init__()
        self.net = StackedMLP(k, obs_dim, 2 * act_dim, generators, hidden)
        self.act_dim = act_dim
        self.log_std_range = tuple(log_std_range)

    def _dist(self, obs):
        mu, log_std = self.net(obs).chunk(2, dim=-1)
        log_std = log_std.clamp(*self.log_std_range)
        return mu, log_std

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mu, log_std = self._dist(obs)
        a = act.clamp(-1 + 1e-6, 1 - 1e-6)
        pre = torch.atanh(a)
        normal = torch.distributions.Normal(mu, log_std.exp())
        return (normal.log_prob(pre) - torch.log1p(-a.pow(2) + 1e-6)).sum(-1)

    def sample(self, obs: torch.Tensor, generators: list[torch.Generator] | None = None):
        """A reparameterised sample and its log-probability (noise from each seed's generator)."""
        mu, log_std = self._dist(obs)
        std = log_std.exp()
        eps = randn_per_seed(generators, tuple(mu.shape[1:]), mu.device) if generators else torch.randn_like(mu)
        pre = mu + std * eps
        a = torch.tanh(pre)
        logp = (torch.distributions.Normal(mu, std).log_prob(pre) - torch.log1p(-a.pow(2) + 1e-6)).sum(-1)
        return a, logp

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        mu, _ = self._dist(obs)
        return torch.tanh(mu)


def chi2_f_star_t(y: torch.Tensor) -> torch.Tensor:
    """Chi-square f* restricted to w >= 0 (see ``algorithms.common``): y + y^2/4 for y > -2, else -1."""
    return torch.where(y > -2.0, y + y * y / 4.0, torch.full_like(y, -1.0))


def chi2_w_star_t(y: torch.Tensor) -> torch.Tensor:
    """w*(y) = (1 + y/2)_+ (Eq 11, xi_r = 1)."""
    return torch.clamp(1.0 + y / 2.0, min=0.0)


def l1_penalty(module: nn.Module) -> torch.Tensor:
    """Sum over seeds of the L1 norm of the weights (Table 4's L1 regularisation)."""
    return sum(p.abs().sum() for name, p in module.named_parameters() if name.endswith("weight") and p.dim() == 3
               and "norms" not in name)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.lerp_(s, tau)


def make_adam(params, lr: float, fused: bool = False) -> torch.optim.Adam:
    return torch.optim.Adam(params, lr=lr, fused=True) if fused else torch.optim.Adam(params, lr=lr)


def autocast(precision: str, device: torch.device):
    """bfloat16 autocast for ``precision == "bf16"`` (matrix products in bf16, reductions in fp32)."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision {precision!r}: use 'fp32' or 'bf16'")
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def linear_decay(optimizer: torch.optim.Optimizer, total_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear learning-rate decay to 0 over ``total_steps`` (Table 4)."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: max(0.0, 1.0 - step / max(1, total_steps)))


def episode_returns(part: dict) -> np.ndarray:
    """Summed rewards per episode; an episode ends at a terminal or a timeout (the last transition of a part
    closes its last episode)."""
    rewards = np.asarray(part["rewards"], dtype=np.float64)
    if rewards.size == 0:
        return rewards
    ends = np.asarray(part["terminals"], dtype=bool)
    if "timeouts" in part:
        ends = ends | np.asarray(part["timeouts"], dtype=bool)
    ends = ends.copy()
    ends[-1] = True
    stops = np.flatnonzero(ends) + 1
    return np.add.reduceat(rewards, np.concatenate([[0], stops[:-1]]))


def episode_return_range(part: dict) -> float:
    """max - min episode return of ``part`` (0 for fewer than two episodes)."""
    r = episode_returns(part)
    return float(r.max() - r.min()) if r.size > 1 else 0.0


class OfflineData:
    """Expert and sub-optimal transitions as tensors, and seed-stacked half/half batches."""

    KEYS = ("observations", "actions", "rewards", "costs", "next_observations", "terminals")

    def __init__(self, expert: dict, suboptimal: dict, device: torch.device):
        self.expert = {k: torch.as_tensor(np.asarray(expert[k]), dtype=torch.float32, device=device) for k in self.KEYS}
        self.suboptimal = {k: torch.as_tensor(np.asarray(suboptimal[k]), dtype=torch.float32, device=device)
                           for k in self.KEYS}
        self.obs_dim = self.expert["observations"].shape[1]
        # the lowest reward of either part (IDVE's floor for flagged moves)
        self.min_reward = float(min(self.expert["rewards"].min(), self.suboptimal["rewards"].min()))
        self.act_dim = self.expert["actions"].shape[1]
        self.device = device
        # the spread of episode returns over both parts (f-DVL's reward scaling)
        self.return_range = max(episode_return_range(expert), episode_return_range(suboptimal))

    def sample(self, part: str, n: int, generators: list[torch.Generator]) -> dict:
        """[K, n] transitions of ``part`` ("expert" or "suboptimal"), row k from seed k's generator."""
        data = self.expert if part == "expert" else self.suboptimal
        idx = randint_per_seed(generators, data["observations"].shape[0], n, self.device)
        return {key: v[idx] for key, v in data.items()}

    def diagnostic_batch(self, part: str, k: int, n: int = 2048) -> dict:
        """[k, n'] evenly spaced transitions of ``part`` (n' = min(n, size)): deterministic, so measuring a run
        draws nothing from its generators."""
        data = self.expert if part == "expert" else self.suboptimal
        size = data["observations"].shape[0]
        idx = torch.linspace(0, size - 1, min(n, size), device=self.device).long()
        return {key: v[idx].expand(k, *v[idx].shape) for key, v in data.items()}

    def mixed(self, batch_size: int, generators: list[torch.Generator]) -> tuple[dict, dict]:
        """Half expert, half sub-optimal (Appendix A.2); returns (expert half, whole batch)."""
        e = self.sample("expert", batch_size // 2, generators)
        o = self.sample("suboptimal", batch_size - batch_size // 2, generators)
        return e, {key: torch.cat([e[key], o[key]], dim=1) for key in e}


def config_dict(cfg) -> dict:
    return asdict(cfg) if is_dataclass(cfg) else dict(cfg)


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Atomic: a temporary file, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path, device: torch.device) -> dict:
    """weights_only=True (no code runs from the file); a refusal is a one-line ``CheckpointError``."""
    from algorithms.sac import load_weights

    return load_weights(path, map_location=device)


class StackedAgent:
    """State handling shared by the seed-stacked agents: subclasses set ``cfg``, ``seeds``,
    ``schedulers``, ``batch_gens`` and ``step`` and list their ``modules()`` and ``optimizers()``."""

    def modules(self) -> dict:
        raise NotImplementedError

    def optimizers(self) -> dict:
        raise NotImplementedError

    def extra_state(self) -> dict:
        return {}

    def load_extra_state(self, state: dict) -> None:
        pass

    def state_dict(self) -> dict:
        return {"config": self.cfg.to_dict(), "seeds": self.seeds, "step": self.step,
                "modules": {k: m.state_dict() for k, m in self.modules().items()},
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()},
                "schedulers": [s.state_dict() for s in self.schedulers],
                "batch_gens": [g.get_state() for g in self.batch_gens], "extra": self.extra_state()}

    def load_state_dict(self, state: dict) -> None:
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])
        for s, st in zip(self.schedulers, state["schedulers"]):
            s.load_state_dict(st)
        for g, st in zip(self.batch_gens, state["batch_gens"]):
            g.set_state(st)
        self.step = state["step"]
        self.load_extra_state(state.get("extra", {}))
