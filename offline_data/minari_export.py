"""Export a MuJoCo dataset of ``offline_data.mujoco`` as a Minari dataset (https://minari.farama.org), so that
Minari users can load the benchmark's data with ``minari.load_dataset``.

Written with Minari's own writer (``minari.create_dataset_from_buffers``, HDF5 storage), which needs
``minari`` and ``h5py`` but not jax (only Minari's ``DataCollector`` does). Dataset ids follow Minari's
``mujoco/halfcheetah/expert-v0`` pattern: ``idve-bench/<task>/<kind>-v0``, under a datasets root of the caller's
choice (``MINARI_DATASETS_PATH=ROOT`` makes ``minari.load_dataset(id)`` find them there).

Per episode, Minari holds ``T + 1`` observations (the last one the final next observation), ``T`` actions,
rewards, terminations and truncations, and ``T + 1`` infos, the first being the reset's. So the cost of step
``t`` is ``infos["cost"][t + 1]``, and ``infos["cost"][0]`` is the 0.0 that the tasks' ``reset`` reports. The
observations keep the stored float32 (the observation space says so). The environment spec is the task's
registered gymnasium id (entry point ``envs.mujoco_tasks:...``) with the dataset's task parameters, so
``dataset.recover_environment()`` gives the task wherever this package is installed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from envs import mujoco_task

NAMESPACE = "idve-bench"
VERSION = 0
INSTALL_HINT = "pip install minari==0.5.4 h5py==3.16.0 (both are in requirements.txt: make setup installs them)"


def require_minari() -> None:
    """A one-line ValueError naming what to install when Minari or its HDF5 storage (h5py) is missing."""
    for module in ("minari", "h5py"):
        try:
            __import__(module)
        except ImportError:
            raise ValueError(f"{module} is not installed: {INSTALL_HINT}") from None


def dataset_id(task: str, kind: str) -> str:
    return f"{NAMESPACE}/{mujoco_task(task).name}/{kind}-v{VERSION}"


def episode_slices(arrays: dict) -> list[slice]:
    """The rows of each episode, in order. A ValueError names the first episode that is not one contiguous run of
    rows, whose observations do not follow its next observations, or that ends neither terminal nor cut."""
    ids = arrays["episode_ids"]
    if not len(ids):
        raise ValueError("the dataset has no transitions")
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ends = np.r_[starts[1:], len(ids)]
    if len(np.unique(ids[starts])) != len(starts):
        raise ValueError("episode rows are not contiguous: an episode id appears in two separate runs of rows")
    out = []
    for s, e in zip(starts, ends):
        if not np.array_equal(arrays["observations"][s + 1:e], arrays["next_observations"][s:e - 1]):
            raise ValueError(f"episode {ids[s]}: observations do not follow next_observations")
        if not (arrays["terminals"][e - 1] or arrays["timeouts"][e - 1]):
            raise ValueError(f"episode {ids[s]}: its last transition is neither terminal nor a timeout")
        out.append(slice(int(s), int(e)))
    return out


def episode_buffers(arrays: dict, slices: list[slice] | None = None) -> list:
    """One ``minari.data_collector.EpisodeBuffer`` per episode (see the module docstring for the layout)."""
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for i, sl in enumerate(slices if slices is not None else episode_slices(arrays)):
        obs = np.concatenate([arrays["observations"][sl], arrays["next_observations"][sl][-1:]])
        cost = np.concatenate([[0.0], arrays["costs"][sl].astype(np.float64)])   # infos[0] is the reset's
        buffers.append(EpisodeBuffer(
            id=i, observations=obs, actions=arrays["actions"][sl], rewards=arrays["rewards"][sl].astype(np.float64),
            terminations=arrays["terminals"][sl].astype(bool), truncations=arrays["timeouts"][sl].astype(bool),
            infos={"cost": cost}))
    return buffers


def _spaces(ds, env):
    import gymnasium as gym

    obs_space = env.observation_space
    obs = gym.spaces.Box(np.broadcast_to(obs_space.low, obs_space.shape).astype(np.float32),
                         np.broadcast_to(obs_space.high, obs_space.shape).astype(np.float32),
                         dtype=ds["observations"].dtype.type)
    return obs, env.action_space


def _requirements(meta: dict) -> list[str]:
    """What loading the environment needs, pip-style: the gymnasium the data were made with, the MuJoCo installed
    (the data's metadata predates recording it; requirements.txt pins it), and this package (its ``envs``)."""
    from importlib.metadata import PackageNotFoundError, version

    out = []
    if meta.get("versions", {}).get("gymnasium"):
        out.append(f"gymnasium=={meta['versions']['gymnasium']}")
    try:
        out.append(f"mujoco=={meta.get('versions', {}).get('mujoco') or version('mujoco')}")
    except PackageNotFoundError:
        out.append("mujoco")
    return [*out, "idve-bench"]


@contextmanager
def _datasets_root(root: Path):
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def export_minari(ds, root: Path, force: bool = False) -> Path:
    """Write ``ds`` (an ``offline_data.mujoco.Dataset``) as the Minari dataset ``dataset_id(task, kind)`` under
    ``root``, and return its folder. It is built in a temporary folder beside it and moved into place, so an
    interrupted export leaves nothing half-written. An existing export is refused unless ``force``."""
    require_minari()
    import gymnasium as gym
    import minari

    meta = ds.metadata
    task, kind = meta["task"], meta["kind"]
    did = dataset_id(task, kind)
    root = Path(root)
    final = root / did
    if final.exists() and not force:
        raise ValueError(f"{final} already exists; pass --force to replace it")
    try:
        slices = episode_slices(ds.arrays)
    except ValueError as exc:
        raise ValueError(f"{did}: {exc}") from None
    params = {k: v for k, v in meta.get("task_parameters", {}).items() if k != "max_episode_steps"}
    base = gym.spec(mujoco_task(task).env_id)
    steps = meta.get("task_parameters", {}).get("max_episode_steps", base.max_episode_steps)
    spec = gym.envs.registration.EnvSpec(id=base.id, entry_point=base.entry_point, max_episode_steps=steps,
                                         kwargs={**base.kwargs, **params})
    env = gym.make(spec)
    obs_space, act_space = _spaces(ds, env)
    gen = meta.get("generator", {})
    description = (f"idve-bench {task} {kind} data ({len(ds)} transitions; content checksum {meta['checksum']}, "
                   f"made at commit {meta.get('git_commit')}). Per step: reward; cost in infos['cost'][t + 1] "
                   f"(infos[0] is the reset's). Task parameters: {meta.get('task_parameters')}.")
    root.mkdir(parents=True, exist_ok=True)
    tmp_root = Path(tempfile.mkdtemp(dir=root, prefix=".minari-export."))
    try:
        with _datasets_root(tmp_root), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*author_email.*")
            minari.create_dataset_from_buffers(
                did, episode_buffers(ds.arrays, slices), env=env, eval_env=spec,
                observation_space=obs_space, action_space=act_space,
                algorithm_name=gen.get("algorithm") or ("SAC-Lagrangian expert, mean action" if kind == "expert"
                                                        else "SAC replay buffer, early-stopped"),
                author="idve-bench", code_permalink=f"idve-bench@{meta.get('git_commit')}",
                description=description, requirements=_requirements(meta), data_format="hdf5")
        namespace_file = tmp_root / NAMESPACE / "namespace_metadata.json"
        if namespace_file.exists() and not (root / NAMESPACE / "namespace_metadata.json").exists():
            (root / NAMESPACE).mkdir(parents=True, exist_ok=True)
            os.replace(namespace_file, root / NAMESPACE / "namespace_metadata.json")
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():              # the old export is moved aside, not deleted, until the new one is in
            aside = tmp_root / "replaced"
            os.replace(final, aside)
            try:
                os.replace(tmp_root / did, final)
            except BaseException:
                os.replace(aside, final)
                raise
        else:
            os.replace(tmp_root / did, final)
    finally:
        env.close()
        shutil.rmtree(tmp_root, ignore_errors=True)
    return final
