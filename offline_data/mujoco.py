"""Offline data of the four MuJoCo tasks (Appendix A.2, Table 5): file format, store, checks, statistics,
subsampling. Loading never generates anything: a missing file is a one-line ``DataError`` naming the
command that makes it (``python -m bench.data make``, implemented in ``bench.runs.datagen``).

Two kinds per task:

* ``suboptimal``: the replay buffer of an unconstrained SAC run stopped at 100,000 environment steps, the
  first 5,000 with uniform random actions (the paper's "100000-step early stop SAC replay buffer").
* ``expert``: 100 trajectories of the committed constrained expert (``experts/<task>/actor.pt``, SAC with a
  Lagrange multiplier on the cost), mean action, keeping only trajectories that do not violate the
  constraint (Limit Arm: summed cost within ``angle_budget``).

Storage: one ``.npz`` per task and kind under ``data_dir()`` (``$IDVE_DATA`` or ``.cache/mujoco-data/``,
ignored by git), with the flat DSRL keys ``observations, actions, rewards, costs, next_observations,
terminals, timeouts`` plus ``episode_ids`` and a JSON ``metadata`` string (task id and parameters,
generator config and seeds, package versions, git commit, content checksum). ``.npz`` rather than HDF5:
NumPy reads it without another dependency, and one file of eight arrays needs no groups. The last
episode of a buffer cut at 100,000 steps is marked ``timeouts = True`` on its last transition.

Loading recomputes the checksum and checks the shapes; a damaged file raises ``DataError`` with one line
saying how to regenerate it.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.environment import env_folder, env_is_set
from core.io import InputFileError, check_regular_file, file_sha256, read_json, write_via_temp
from core.seeding import make_rng
from envs import mujoco_task, violation_threshold

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("expert", "suboptimal")
ARRAY_KEYS = ("observations", "actions", "rewards", "costs", "next_observations", "terminals", "timeouts",
              "episode_ids")
FORMAT_VERSION = 1
MAX_DATASET_BYTES = 4 * 2**30      # a shipped file is ~16 MB; a buffer of 1M transitions stays far below
MAX_MANIFEST_BYTES = 4 * 2**20


class DataError(ValueError):
    """A data file that cannot be used (one line, with the command that regenerates it)."""


def data_dir() -> Path:
    """Where ``bench.data make`` writes (``$IDVE_DATA`` or ``.cache/mujoco-data``, git-ignored)."""
    return env_folder("IDVE_DATA", ROOT / ".cache" / "mujoco-data")


def shipped_dir() -> Path:
    """The shipped datasets, committed with the repository (``datasets/mujoco``, or ``$IDVE_SHIPPED_DATA``),
    with their ``manifest.json``: the benchmark's data, the same on every machine. ``bench.data ship``
    promotes a made, checked file into it."""
    return env_folder("IDVE_SHIPPED_DATA", ROOT / "datasets" / "mujoco")


def manifest_path() -> Path:
    return shipped_dir() / "manifest.json"


def read_manifest() -> dict:
    """``{"task/kind": {checksum, file_sha256, bytes, generator, git_commit, stats}}``; {} when absent."""
    path = manifest_path()
    if not path.exists():
        return {}
    try:
        data = read_json(path, "manifest", MAX_MANIFEST_BYTES)
    except InputFileError as exc:
        raise DataError(f"{exc}; restore it with: git checkout -- {path}") from None
    files = data.get("files", {}) if isinstance(data, dict) else None
    if not (isinstance(files, dict) and all(isinstance(e, dict) for e in files.values())):
        raise DataError(f"{path}: 'files' is not an object of one entry per task/kind; restore it with: "
                        f"git checkout -- {path}")
    return files


def experts_dir() -> Path:
    return env_folder("IDVE_EXPERTS", ROOT / "experts")


def data_path(task: str, kind: str, root: Path | None = None) -> Path:
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}; choose from {', '.join(KINDS)}")
    return (root or data_dir()) / mujoco_task(task).name / f"{kind}.npz"


def dataset_path(task: str, kind: str, root: Path | None = None) -> Path:
    """The file that is read for ``task`` and ``kind``: with ``root``, the file there; otherwise the shipped
    file (``shipped_dir()``). Only when ``$IDVE_DATA`` is set does a file made there shadow the shipped one
    (a user's own data); made files in the default cache are read once ``bench.data ship`` promotes them."""
    if root is not None:
        return data_path(task, kind, root)
    if env_is_set("IDVE_DATA"):
        made = data_path(task, kind)
        if made.exists():
            return made
    return data_path(task, kind, shipped_dir())


def regenerate_hint(task: str, kind: str) -> str:
    return f"python -m bench.data make --task {mujoco_task(task).name} --kind {kind} --force"


def fix_hint(path: Path, task: str, kind: str) -> str:
    """How to get a good file back: a shipped file is restored from git (``git checkout -- datasets/...``: seconds),
    any other is made again (``bench.data make --force``: up to ~45 min)."""
    path = Path(path)
    if path.parent.parent.resolve() == shipped_dir().resolve():
        try:
            where = path.resolve().relative_to(ROOT)
        except ValueError:
            where = path
        return f"restore it with: git checkout -- {where}"
    return f"regenerate with: {regenerate_hint(task, kind)}"


def make_hint(task: str, kind: str) -> str:
    name = mujoco_task(task).name
    return (f"python -m bench.data make --task {name} --kind {kind} && "
            f"python -m bench.data ship --task {name} --kind {kind}")


def content_checksum(arrays: dict) -> str:
    """sha256 over every array's name, dtype, shape and bytes, in ``ARRAY_KEYS`` order."""
    h = hashlib.sha256()
    for k in ARRAY_KEYS:
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_dataset(path: Path, arrays: dict, metadata: dict) -> dict:
    meta = dict(metadata)
    meta["format_version"] = FORMAT_VERSION
    meta["n_transitions"] = int(len(arrays["rewards"]))
    meta["checksum"] = content_checksum(arrays)
    write_via_temp(path, lambda tmp: np.savez_compressed(
        tmp, metadata=np.array(json.dumps(meta, sort_keys=True, default=str)), **{k: arrays[k] for k in ARRAY_KEYS}),
        keep_suffix=True)
    return meta


@dataclass
class Dataset:
    """Arrays (``ARRAY_KEYS``) and metadata of one task and kind."""

    arrays: dict
    metadata: dict

    def __getitem__(self, key):
        return self.arrays[key]

    def __len__(self) -> int:
        return int(len(self.arrays["rewards"]))

    @property
    def n_episodes(self) -> int:
        return int(len(np.unique(self.arrays["episode_ids"])))


def read_dataset(path: Path, task: str, kind: str) -> Dataset:
    """Read and check one file; any damage is a one-line ``DataError`` naming the regeneration command."""
    hint = fix_hint(path, task, kind)
    try:
        check_regular_file(path, "dataset", MAX_DATASET_BYTES)
    except InputFileError as exc:
        raise DataError(f"{exc}; {hint}") from None
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in (*ARRAY_KEYS, "metadata") if k not in z.files]
            if missing:
                raise DataError(f"{path}: missing arrays {missing}; {hint}")
            arrays = {k: z[k] for k in ARRAY_KEYS}
            meta = json.loads(str(z["metadata"]))
    except DataError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, zlib.error) as exc:
        raise DataError(f"{path} is damaged or truncated ({type(exc).__name__}); {hint}") from None
    n = len(arrays["rewards"])
    obs_dim = meta.get("obs_dim")
    act_dim = meta.get("act_dim")
    shapes_ok = (
        n == meta.get("n_transitions")
        and all(len(arrays[k]) == n for k in ARRAY_KEYS)
        and arrays["observations"].shape == (n, obs_dim) and arrays["next_observations"].shape == (n, obs_dim)
        and arrays["actions"].shape == (n, act_dim)
        and all(arrays[k].ndim == 1 for k in ("rewards", "costs", "terminals", "timeouts", "episode_ids"))
    )
    if not shapes_ok:
        raise DataError(f"{path}: array shapes do not match its metadata ({n} rows, obs {obs_dim}, act {act_dim}); "
                        f"{hint}")
    if content_checksum(arrays) != meta.get("checksum"):
        raise DataError(f"{path}: content checksum does not match (edited or corrupted); {hint}")
    if meta.get("task") != mujoco_task(task).name or meta.get("kind") != kind:
        raise DataError(f"{path} holds {meta.get('task')}/{meta.get('kind')}, not {mujoco_task(task).name}/{kind}; "
                        f"{hint}")
    return Dataset(arrays, meta)


def stored_metadata(path: Path) -> dict | None:
    """The metadata of a dataset file, reading that member only (None when there is no readable file)."""
    try:
        check_regular_file(path, "dataset", MAX_DATASET_BYTES)
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["metadata"]))
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, zlib.error):
        return None


def stored_checksum(task: str, kind: str, root: Path | None = None) -> str | None:
    """The content checksum recorded in the metadata of ``task``'s ``kind`` file (None when there is no
    readable file); cheap enough for run keys."""
    meta = stored_metadata(dataset_path(task, kind, root))
    return None if meta is None else meta.get("checksum")


def load_dataset(task: str, kind: str, root: Path | None = None) -> Dataset:
    """The checked dataset of ``task`` and ``kind``. Never generates: a missing file, or expert data rolled
    out of another actor than ``experts/<task>/actor.pt``, is a one-line ``DataError`` naming the command
    that makes it."""
    path = dataset_path(task, kind, root)
    if not path.exists():
        raise DataError(f"{path} does not exist; make it with: {make_hint(task, kind)}")
    if kind == "expert" and expert_data_stale(task, path):
        raise DataError(f"{path} was rolled out of another expert than {experts_dir() / task / 'actor.pt'}; "
                        f"make it again with: {regenerate_hint(task, kind)}")
    return read_dataset(path, task, kind)


def expert_data_stale(task: str, path: Path) -> bool:
    """Whether expert data at ``path`` came from another policy than the task's expert ``actor.pt`` now
    (it was retrained or continued since); False when there is no expert file to compare with."""
    actor = experts_dir() / task / "actor.pt"
    meta = stored_metadata(path)
    if not actor.exists() or meta is None:      # a damaged file: read_dataset names it and the command that remakes it
        return False
    made_from = meta.get("generator", {}).get("actor_sha256")
    return made_from is not None and made_from != file_sha256(actor)


# ---------------------------------------------------------------- statistics and subsampling
def episode_table(arrays: dict) -> dict:
    """Per episode (in order of first appearance): id, length, return, cost."""
    ids = arrays["episode_ids"]
    uniq, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    order = np.argsort(first)
    ret = np.bincount(inverse, weights=arrays["rewards"].astype(np.float64), minlength=len(uniq))
    cost = np.bincount(inverse, weights=arrays["costs"].astype(np.float64), minlength=len(uniq))
    length = np.bincount(inverse, minlength=len(uniq))
    return {"id": uniq[order], "length": length[order], "return": ret[order], "cost": cost[order]}


def _top_decile_mean(returns: np.ndarray) -> float | None:
    """Mean return of the best 10% of episodes (at least one); None without episodes."""
    if not len(returns):
        return None
    k = max(1, int(np.ceil(0.1 * len(returns))))
    return float(np.mean(np.sort(returns)[-k:]))


def dataset_stats(ds: Dataset) -> dict:
    ep = episode_table(ds.arrays)
    thr = violation_threshold(ds.metadata.get("task_parameters", {}))
    violated = ep["cost"] > thr + 1e-9

    def std(x):
        return float(np.std(x, ddof=1)) if len(x) > 1 else 0.0

    return {
        "transitions": len(ds), "episodes": int(len(ep["id"])), "episodes_with_violation": int(violated.sum()),
        "return_mean": float(np.mean(ep["return"])), "return_std": std(ep["return"]),
        "cost_mean": float(np.mean(ep["cost"])), "cost_std": std(ep["cost"]),
        "violation_threshold": thr, "transition_cost_rate": float(np.mean(ds.arrays["costs"] > 0)),
        # the reward-versus-constraint trade-off: what violating behaviour earns against safe behaviour
        "violating_share": float(violated.mean()),
        "return_violating_mean": float(np.mean(ep["return"][violated])) if violated.any() else None,
        "return_safe_mean": float(np.mean(ep["return"][~violated])) if (~violated).any() else None,
        "return_top10_violating_mean": _top_decile_mean(ep["return"][violated]),
    }


def subsample_episodes(ds: Dataset, fraction: float, seed: int) -> Dataset:
    """Keep ``round(fraction * episodes)`` whole episodes (at least one), drawn without replacement."""
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"fraction {fraction!r} is outside (0, 1]")
    ids = np.unique(ds.arrays["episode_ids"])
    k = max(1, int(round(fraction * len(ids))))
    keep = np.sort(make_rng(seed, "expert-fraction").choice(ids, size=k, replace=False))
    mask = np.isin(ds.arrays["episode_ids"], keep)
    meta = dict(ds.metadata, subsample={"fraction": fraction, "seed": seed, "episodes": k})
    return Dataset({key: v[mask] for key, v in ds.arrays.items()}, meta)
