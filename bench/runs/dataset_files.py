"""The MuJoCo dataset files: what each holds (``bench.data info``), what the shipped datasets' manifest
(``datasets/mujoco/manifest.json``) records of each file (checksums, size, the command that makes it again, Table 5's
statistics), and each shipped file checked against it (``bench.data verify``, which checks the point-arena files of
``datasets/arena`` against their manifest too)."""

from __future__ import annotations

import json
from pathlib import Path


def info_rows(tasks, kinds, root=None) -> list[dict]:
    from offline_data.mujoco import DataError, dataset_path, dataset_stats, read_dataset

    rows = []
    for task in tasks:
        for kind in kinds:
            path = dataset_path(task, kind, root)
            row = {"task": task, "kind": kind, "path": str(path)}
            if not path.exists():
                row.update(present=False, checksum_ok=None)
            else:
                try:
                    ds = read_dataset(path, task, kind)
                    row.update(present=True, checksum_ok=True, **dataset_stats(ds),
                               generated_by=ds.metadata.get("git_commit"))
                except DataError as exc:
                    row.update(present=True, checksum_ok=False, error=str(exc))
            rows.append(row)
    return rows


def make_command(meta: dict) -> str:
    """The ``bench.data make`` command that makes a file again: every generator setting that differs from
    ``DataConfig``'s defaults as a ``--set``."""
    from dataclasses import asdict

    from bench.runs.datagen import DataConfig

    defaults = asdict(DataConfig())
    made = meta.get("generator", {}).get("data", {})
    extra = "".join(f" --set {k}={json.dumps(v, separators=(',', ':'))}" for k, v in sorted(made.items())
                    if k in defaults and v != defaults[k] and not (k == "task_kwargs" and not v))
    return f"python -m bench.data make --task {meta['task']} --kind {meta['kind']}{extra}"


def manifest_entry(path: Path, ds) -> dict:
    """What the manifest records of one shipped file: checksums, size, how it was made, Table 5's statistics."""
    from core.io import file_sha256
    from offline_data.mujoco import dataset_stats

    meta = ds.metadata
    return {"checksum": meta["checksum"], "file_sha256": file_sha256(path), "bytes": path.stat().st_size,
            "path": f"{meta['task']}/{meta['kind']}.npz",
            "generator": meta.get("generator", {}), "git_commit": meta.get("git_commit"),
            "command": make_command(meta),
            "stats": dataset_stats(ds)}


def write_manifest(entries: dict) -> Path:
    from core.io import atomic_write_text
    from offline_data.mujoco import manifest_path

    path = manifest_path()
    total = sum(e["bytes"] for e in entries.values())
    doc = {"about": "The shipped MuJoCo datasets of idve-bench: one entry per task/kind (content checksum of the "
                    "arrays, sha256 and size of the file, the command and commit that made it, Table 5's statistics). "
                    "Checked by `python -m bench.data verify`; written by `python -m bench.data ship`.",
           "total_bytes": total, "files": dict(sorted(entries.items()))}
    atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=False, default=str) + "\n")
    return path

def verify_rows(tasks, kinds) -> list[dict]:
    """Each shipped file against the manifest: present, content checksum, file sha256."""
    from core.io import file_sha256
    from offline_data.mujoco import DataError, data_path, read_dataset, read_manifest, shipped_dir

    entries = read_manifest()
    rows = []
    for task in tasks:
        for kind in kinds:
            path = data_path(task, kind, shipped_dir())
            entry = entries.get(f"{task}/{kind}")
            row = {"task": task, "kind": kind, "path": str(path), "present": path.exists(),
                   "in_manifest": entry is not None, "ok": False}
            if path.exists() and entry is not None:
                try:
                    ds = read_dataset(path, task, kind)
                    sha = file_sha256(path)
                    match = _matching_entry(entry, ds.metadata["checksum"], sha)
                    row["checksum_ok"] = ds.metadata["checksum"] == match.get("checksum")
                    row["file_sha256_ok"] = sha == match.get("file_sha256")
                    row["ok"] = row["checksum_ok"] and row["file_sha256_ok"]
                    if row["ok"] and match is not entry:
                        row["note"] = "the file before a ship that was cut off; ship again to finish it"
                except DataError as exc:
                    row["error"] = str(exc)
                except (KeyError, TypeError, AttributeError):
                    row["error"] = f"the manifest entry {task}/{kind} has no checksum or file_sha256"
            if not row["ok"]:
                row["restore"] = restore_command(path)
            rows.append(row)
    return rows


def _matching_entry(entry, checksum: str, sha: str) -> dict:
    """``entry``, or its ``previous`` (a ship cut off between the manifest and the file) when the file is that one."""
    if not isinstance(entry, dict):
        raise TypeError("not an object")
    previous = entry.get("previous")
    if isinstance(previous, dict) and (entry.get("checksum"), entry.get("file_sha256")) != (checksum, sha) \
            and (previous.get("checksum"), previous.get("file_sha256")) == (checksum, sha):
        return previous
    return entry


def restore_command(path: Path) -> str:
    """How to get a shipped file and the manifest back as committed: ``git checkout -- datasets/...``."""
    from offline_data.mujoco import manifest_path

    return f"git checkout -- {_relative(path)} {_relative(manifest_path())}"


def check_manifest_entries(setting: str, root: Path | None = None) -> None:
    """A one-line ``DataError`` when the arena manifest's entry of a built-in ``setting`` is not an object with a
    checksum (the run keys and ``bench.data make`` read it; the check lives here, outside ``offline_data.arena``,
    whose code the arena records' hash covers)."""
    from offline_data.arena import KINDS, manifest_file, read_manifest
    from offline_data.mujoco import DataError

    files = read_manifest(root)
    for name in (f"{setting}/{kind}" for kind in KINDS):
        if name in files and not (isinstance(files[name], dict) and isinstance(files[name].get("checksum"), str)):
            path = manifest_file(root)
            raise DataError(f"{path}: entry {name!r} is not an object with a checksum; restore it with: git checkout "
                            f"-- {path} (or remake: python -m bench.data make --task arena-{setting})")


def arena_verify_rows(settings, kinds, root: Path | None = None) -> list[dict]:
    """Each shipped point-arena file (``datasets/arena``) against the arena manifest, as ``verify_rows`` does for
    the MuJoCo files: present, content checksum (``offline_data.arena.read_arena_file``: damage, metadata, manifest)
    and file sha256. A manifest that does not read is a one-line ``DataError``."""
    from core.io import file_sha256
    from offline_data.arena import data_file, manifest_file, read_arena_file, read_manifest
    from offline_data.mujoco import DataError

    files = read_manifest(root)
    rows = []
    for setting in settings:
        for kind in kinds:
            path = data_file(setting, kind, root)
            entry = files.get(f"{setting}/{kind}")
            row = {"task": f"arena-{setting}", "kind": kind, "path": str(path), "present": path.exists(),
                   "in_manifest": entry is not None, "ok": False}
            if row["present"] and entry is not None:
                if not (isinstance(entry, dict) and isinstance(entry.get("checksum"), str)
                        and isinstance(entry.get("file_sha256"), str)):
                    row["error"] = f"the manifest entry {setting}/{kind} has no checksum or file_sha256"
                else:
                    try:
                        read_arena_file(setting, kind, root)
                        row["checksum_ok"] = True
                        row["file_sha256_ok"] = file_sha256(path) == entry["file_sha256"]
                        row["ok"] = row["file_sha256_ok"]
                    except DataError as exc:     # its own restore hint is replaced by the row's, below
                        row["error"] = str(exc).partition("; restore it with")[0]
            if not row["ok"]:
                row["restore"] = f"git checkout -- {_relative(path)} {_relative(manifest_file(root))}"
            rows.append(row)
    return rows


def _relative(path: Path) -> str:
    from offline_data.mujoco import ROOT

    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)
