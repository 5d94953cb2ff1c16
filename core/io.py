"""Canonical JSON, hashes and checksums, atomic writes and safe JSON reads."""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
from pathlib import Path

import numpy as np


def to_jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def canonical_json(obj) -> str:
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))


def config_hash(key: dict) -> str:
    """The first 12 hex digits of the sha256 of ``key``'s canonical JSON."""
    return hashlib.sha256(canonical_json(key).encode()).hexdigest()[:12]


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def temp_name(path: Path, keep_suffix: bool = False) -> Path:
    """A temporary file beside ``path`` whose name is unique to this process and call (two processes writing one
    file never share one): ``.NAME.PID-RANDOM.tmp``, or with ``keep_suffix`` ``.STEM.PID-RANDOM.tmp.SUFFIX`` for
    writers that pick the format from the suffix (``savefig``, ``np.savez``)."""
    path = Path(path)
    tag = f"{os.getpid()}-{os.urandom(4).hex()}"
    if keep_suffix:
        return path.with_name(f".{path.stem}.{tag}.tmp{path.suffix}")
    return path.with_name(f".{path.name}.{tag}.tmp")


def write_via_temp(path: Path, write, keep_suffix: bool = False) -> None:
    """``write(tmp)`` to a :func:`temp_name` beside ``path``, then rename it onto ``path``: a crash never leaves
    half a file, and two processes writing ``path`` at once never share a temporary file (the last rename wins;
    each is whole). The temporary file is removed when ``write`` fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path, keep_suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, then rename: a crash never leaves half a file."""

    def write(tmp: Path) -> None:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)   # records are shared (cluster store): umask
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())

    write_via_temp(path, write)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def dumps(record) -> str:
    """JSON with -inf written as -Infinity (Python's json reads it back; it is the reward of a
    rollout that never reaches the goal)."""
    return json.dumps(to_jsonable(record), indent=1, allow_nan=True)


def strict_jsonable(obj):
    """``obj`` with every non-finite float replaced by None, for strict JSON (RFC 8259) readers."""
    obj = to_jsonable(obj)
    if isinstance(obj, dict):
        return {k: strict_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [strict_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


class JSONFileError(ValueError):
    """A JSON file that cannot be used (one line naming the file and why)."""


MAX_JSON_BYTES = 64 * 2**20
MAX_JSON_DEPTH = 64

_OS_REASONS = {
    "EROFS": "read-only file system", "EACCES": "permission denied", "EPERM": "operation not permitted",
    "ENOSPC": "no space left on device", "EDQUOT": "disk quota exceeded", "ENOTDIR": "a parent is not a directory",
    "EISDIR": "it is a directory", "ENAMETOOLONG": "name too long", "ENOENT": "no such file or directory",
    "EEXIST": "a file of that name exists", "EIO": "input/output error", "EFBIG": "file too large",
}


def os_reason(exc: OSError) -> str:
    """A short reason for an ``OSError`` (errno name spelt out), no path, no traceback."""
    import errno as _errno

    name = _errno.errorcode.get(exc.errno or -1, "")
    if _OS_REASONS.get(name) or exc.strerror:
        return _OS_REASONS.get(name) or exc.strerror
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def json_depth(obj) -> int:
    """Nesting depth of a parsed JSON value (a scalar is 0, ``[]`` is 1), without recursion."""
    depth, stack = 0, [(obj, 0)]
    while stack:
        value, d = stack.pop()
        if isinstance(value, (list, dict)):
            d += 1
            depth = max(depth, d)
            stack.extend((v, d) for v in (value.values() if isinstance(value, dict) else value))
    return depth


def parse_json_bytes(raw: bytes, where: str, max_depth: int = MAX_JSON_DEPTH):
    """``raw`` as JSON, or a one-line :class:`JSONFileError` naming ``where``: not UTF-8, not JSON, too deep."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise JSONFileError(f"{where} is not UTF-8 text (bad byte at offset {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise JSONFileError(f"{where} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise JSONFileError(f"{where} is nested too deeply (at most {max_depth} levels are allowed)") from None
    if json_depth(data) > max_depth:
        raise JSONFileError(f"{where} is nested too deeply (at most {max_depth} levels are allowed)")
    return data


InputFileError = JSONFileError     # the same one-line error for any file we read (JSON or not)


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _checked(st: os.stat_result, where: str, max_bytes: int) -> int:
    if not stat.S_ISREG(st.st_mode):
        raise InputFileError(f"{where} is {_file_kind(st.st_mode)}; only a regular file is read")
    if st.st_size > max_bytes:
        raise InputFileError(f"{where} is larger than {max_bytes} bytes ({st.st_size}); it is not read")
    return st.st_size


def check_regular_file(path, what: str = "file", max_bytes: int = MAX_JSON_BYTES) -> int:
    """The size of ``path`` when it is a regular file (a link to one counts) of at most ``max_bytes``; else a
    one-line :class:`InputFileError` ``WHAT 'PATH' is a FIFO ...``: for readers that open the file themselves
    (``torch.load``, ``np.load``). A FIFO, a device or a huge file is never opened."""
    where = f"{what} {str(path)!r}"
    if "\0" in str(path):
        raise InputFileError(f"{where}: a NUL byte is not allowed in a path")
    try:
        st = os.stat(path)
    except OSError as exc:
        raise InputFileError(f"{where} cannot be read: {os_reason(exc)}") from None
    return _checked(st, where, max_bytes)


def read_capped(path, what: str = "file", max_bytes: int = MAX_JSON_BYTES) -> bytes:
    """The bytes of ``path``, read only when it is a regular file of at most ``max_bytes`` (checked on the opened
    file, which is opened non-blocking so a FIFO cannot hang us); else a one-line :class:`InputFileError` naming
    it. The one way the package reads a file it did not just write (records, manifests, layouts, configs)."""
    where = f"{what} {str(path)!r}"
    if "\0" in str(path):
        raise InputFileError(f"{where}: a NUL byte is not allowed in a path")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise InputFileError(f"{where} cannot be read: {os_reason(exc)}") from None
    try:
        _checked(os.fstat(fd), where, max_bytes)
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise InputFileError(f"{where} cannot be read: {os_reason(exc)}") from None
    finally:
        os.close(fd)
    raw = b"".join(chunks)
    if len(raw) > max_bytes:      # it grew while we read it
        raise InputFileError(f"{where} is larger than {max_bytes} bytes; it is not read")
    return raw


def read_json(path, what: str = "file", max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH):
    """Read a JSON file safely: a one-line :class:`JSONFileError` ``WHAT 'PATH' ...`` when it cannot be read,
    is not a regular file, is larger than ``max_bytes``, is not UTF-8, is not valid JSON or is nested deeper than
    ``max_depth``. (-Infinity / NaN, which the results store writes, are read back.)"""
    return parse_json_bytes(read_capped(path, what, max_bytes), f"{what} {str(path)!r}", max_depth)
