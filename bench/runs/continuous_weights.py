"""A continuous run's saved state: its checkpoint (checked on load, discarded when damaged), the wall time of its
earlier pieces, ``weights.pt`` / ``figure.pt`` (the networks alone) and the trained agent read back from them."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

from core.io import read_json
from offline_data import task_data

if TYPE_CHECKING:
    from bench.runs.continuous import ContinuousRun


def _checkpoint_step(run: ContinuousRun) -> int:
    """The step of the run's ``timing.json`` (written beside each checkpoint); 0 without one."""
    try:
        return int(read_json(run.timing(), "timing file", 4096)["step"]) if run.checkpoint().exists() else 0
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def load_checkpoint_checked(path: Path, device) -> dict:
    """``algorithms.deep.common.load_checkpoint`` of a regular file of bounded size (``algorithms.sac.load_checked``:
    else a one-line ``CheckpointError``); the check lives outside ``algorithms.deep``, whose code the committed
    records' hash covers."""
    from algorithms.sac import load_checked

    return load_checked(path, map_location=device)


def discard_damaged_checkpoint(run: ContinuousRun, cfg, data, device) -> bool:
    """Whether the run's checkpoint was there and did not load into a fresh agent (damaged, crafted, of other
    shapes): then it is deleted with its timing and one ``warning:`` line, and the run starts from scratch (it is the
    only state kept). A checkpoint that does not load would otherwise fail the run at every retry."""

    ckpt = run.checkpoint()
    if not ckpt.exists():
        return False
    try:
        state = load_checkpoint_checked(ckpt, device)
        agent = run.passport().agent_class()(cfg, data.obs_dim, data.act_dim, run.seeds(), device)
        agent.load_state_dict(state["agent"])
        list(state["history"])
        return False
    except (ValueError, KeyError, TypeError, RuntimeError, IndexError, AttributeError) as exc:  # CheckpointError too
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"warning: [{run.task}] [{run.method}] {ckpt} does not load ({reason[:200]}); discarded, training "
              "starts from scratch", file=sys.stderr, flush=True)
        for stale in (ckpt, run.timing()):
            stale.unlink(missing_ok=True)
        return True


def _time_before(run: ContinuousRun) -> float:
    """The wall time of the pieces before this one: ``timing.json`` beside a checkpoint (0 without either, or
    when it is unreadable: a run resumed from a checkpoint made before timing.json existed counts from here)."""
    if not (run.checkpoint().exists() and run.timing().exists()):
        return 0.0
    try:
        return float(read_json(run.timing(), "timing file", 4096)["train_wall_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


# What the figures call on a trained agent, and the networks that needs: fig7 draws IDVE's ``cost_of``
# ((Q^c - V^c)_+) and IQ-Learn's ``recovered_reward`` (Q and the actor's soft value); ``act`` needs the actor.
FIGURE_MODULES = {"idve": ("actor", "qc", "vc"), "iqlearn": ("actor", "q")}


def saved_networks(path: Path, device) -> dict:
    """``{"step", "seeds", "modules", ...}`` from a checkpoint (its agent part), ``weights.pt``, ``figure.pt`` or
    ``cost.pt``; a file of another shape is a one-line ``CheckpointError``."""
    from algorithms.sac import CheckpointError

    saved = load_checkpoint_checked(path, device)
    part = saved.get("agent", saved) if isinstance(saved, dict) else None
    modules = part.get("modules") if isinstance(part, dict) else None
    if not (isinstance(modules, dict) and all(isinstance(m, dict) for m in modules.values())):
        raise CheckpointError(f"{path}: not a file of networks (no 'modules' of state dicts)")
    return part


def save_weights(run: ContinuousRun) -> Path | None:
    """``weights.pt`` from the run's checkpoint: every network (target copies included), no optimiser states,
    generators or buffers (a 2x256, 5-seed IDVE: ~12 MB of a ~30 MB checkpoint), written atomically; and, for a
    method of ``FIGURE_MODULES``, ``figure.pt`` with those networks alone. None without a checkpoint."""
    from algorithms.deep.common import save_checkpoint
    from core.runtime import pick_device

    if not run.checkpoint().exists():
        return None
    state = saved_networks(run.checkpoint(), pick_device("cpu"))
    save_checkpoint(run.weights(), {"step": state["step"], "seeds": state["seeds"], "modules": state["modules"]})
    save_figure_weights(run, state)
    return run.weights()


def save_figure_weights(run: ContinuousRun, state: dict | None = None) -> Path | None:
    """``figure.pt``: the networks of ``FIGURE_MODULES[run.method]`` from ``state`` (else the run's checkpoint,
    else its ``weights.pt``); None for a method no figure reads or a run without saved networks."""
    from algorithms.deep.common import save_checkpoint
    from core.runtime import pick_device

    names = FIGURE_MODULES.get(run.method)
    if names is None:
        return None
    if state is None:
        source = next((p for p in (run.checkpoint(), run.weights()) if p.exists()), None)
        if source is None:
            return None
        state = saved_networks(source, pick_device("cpu"))
    modules = {name: state["modules"][name] for name in names}
    save_checkpoint(run.figure_weights(), {"step": state["step"], "seeds": state["seeds"], "modules": modules})
    return run.figure_weights()


def load_agent(run: ContinuousRun, needs: tuple[str, ...] | None = None, first: Path | None = None):
    """The trained agent of a finished run. Without ``needs``: its whole state from the checkpoint, else its
    networks from ``weights.pt``. With ``needs`` (the networks a figure calls): the networks alone, from the
    checkpoint, ``weights.pt``, ``figure.pt`` or ``cost.pt``, whichever is there first and holds them all, into a
    freshly seeded agent, so that a figure's sampling is the same from every source (the other networks stay
    untrained: call only what ``needs`` covers)."""
    from core.runtime import pick_device

    device = pick_device()
    expert, _ = task_data(run.task)
    cls = run.passport().entry_point()
    agent = cls(run.config(), expert["observations"].shape[1], expert["actions"].shape[1], run.seeds(), device)
    if needs is None and run.checkpoint().exists():
        agent.load_state_dict(load_checkpoint_checked(run.checkpoint(), device)["agent"])
        return agent
    sources = [run.weights()] if needs is None else [run.checkpoint(), run.weights(), run.figure_weights(),
                                                     run.cost_networks()]
    if needs is not None and first is not None:      # e.g. cost.pt: the same networks on every machine
        sources = [first, *[p for p in sources if p != first]]
    for source in sources:
        if not source.exists():
            continue
        saved = saved_networks(source, device)
        if set(needs or agent.modules()) - set(saved["modules"]):
            continue
        for name, module in agent.modules().items():
            if name in saved["modules"]:
                module.load_state_dict(saved["modules"][name])
        agent.step = saved["step"]
        return agent
    raise FileNotFoundError(f"{run.folder()}: no checkpoint.pt, weights.pt, figure.pt or cost.pt with the networks "
                            f"needed; rerun it with `python -m bench.run table2 --profile {run.profile} --tasks "
                            f"{run.task} --methods {run.method} --force`")
