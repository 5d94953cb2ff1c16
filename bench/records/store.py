"""The results store: one JSON record per run (``bench.records.run_shape`` says where), written atomically.

Kept for callers that read or write records by path; the helpers live in ``core.io``.
"""

from __future__ import annotations

from pathlib import Path

from bench.records.run_shape import read_record
from core.io import atomic_write_text, dumps


class Store:
    def __init__(self, root: str | Path = "results"):
        self.root = Path(root)

    def path(self, method: str, env: str, seed: int, key_hash: str) -> Path:
        return self.root / "runs" / method / env / f"seed{seed}" / key_hash / "record.json"

    def load(self, path: Path) -> dict | None:
        return read_record(path)

    def save(self, path: Path, record: dict) -> None:
        atomic_write_text(path, dumps(record))
