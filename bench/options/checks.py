"""Argument checks shared by the command-line tools: each bad value gives one line naming it and
what is allowed, and exit code 2."""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

SAFE_NAME = re.compile(r"[A-Za-z0-9._-]{1,100}")
SAFE_NAME_RULE = "1-100 characters from A-Z a-z 0-9 . _ -, not '.' or '..'"


def is_safe_name(name) -> bool:
    """A name that is safe as one path component and in a URL or study name: ``[A-Za-z0-9._-]{1,100}``,
    not ``.`` or ``..`` (so no '/', no NUL, no whitespace)."""
    return isinstance(name, str) and SAFE_NAME.fullmatch(name) is not None and name not in (".", "..")


def check_name(name, what: str) -> str:
    """``name`` if :func:`is_safe_name`, else a one-line ``ValueError`` naming ``what`` and the rule."""
    if not is_safe_name(name):
        raise ValueError(f"{what} {name!r} is not allowed: use {SAFE_NAME_RULE}")
    return name


def safe_name(text: str) -> str:
    """argparse type for a name (study, layout): see :func:`is_safe_name`."""
    try:
        return check_name(text, "name")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _int_at_least(text: str, low: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a {what} integer") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"{text!r} is not a {what} integer")
    return v


def positive_int(text: str) -> int:
    return _int_at_least(text, 1, "positive")


MAX_SEEDS = 100     # the tables use 5; a sweep of 10^10 seeds would fill the memory before it said anything


def seed_count(text: str) -> int:
    """argparse type for ``--seeds N``: 1..``MAX_SEEDS``."""
    v = _int_at_least(text, 1, "positive")
    if v > MAX_SEEDS:
        raise argparse.ArgumentTypeError(f"{text!r} is more than {MAX_SEEDS} seeds (allowed: 1..{MAX_SEEDS})")
    return v


MAX_JOBS = 256      # workers of one process; more would start that many processes (or threads) at once


def worker_count(text: str) -> int:
    """argparse type for ``--jobs N``: 1..``MAX_JOBS``."""
    v = _int_at_least(text, 1, "positive")
    if v > MAX_JOBS:
        raise argparse.ArgumentTypeError(f"{text!r} is more than {MAX_JOBS} workers (allowed: 1..{MAX_JOBS})")
    return v


def nonneg_int(text: str) -> int:
    return _int_at_least(text, 0, "non-negative")


def _number(text: str, allowed: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number {allowed}") from None


def fraction(text: str) -> float:
    v = _number(text, "in (0, 1]")
    if not (0.0 < v <= 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} is outside (0, 1]")
    return v


def lam(text: str) -> float:
    v = _number(text, "in (0, 1)")
    if not (0.0 < v < 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} is outside (0, 1)")
    return v


def initial(text: str) -> str:
    if text not in ("dataset", "start"):
        raise argparse.ArgumentTypeError(f"{text!r}: use 'dataset' or 'start'")
    return text


def alpha(text: str) -> float:
    v = _number(text, "or -inf")
    if math.isnan(v) or v == math.inf:
        raise argparse.ArgumentTypeError(f"{text!r}: alpha must be a finite number or -inf")
    return v


INTERRUPTED_RC = 130     # the shell's code for a command ended by SIGINT


def interrupted(what: str = "the runs recorded so far are kept; the same command resumes") -> int:
    """Ctrl-C: one line on stderr (no traceback), exit code 130."""
    print(f"interrupted: {what}", file=sys.stderr, flush=True)
    forget_unhandled_interrupt()
    return INTERRUPTED_RC


BROKEN_PIPE_RC = 141    # 128 + SIGPIPE: what a shell reports for a Unix tool whose reader went away


def exit_with(main) -> None:
    """``sys.exit(main())`` for a command line, quiet when the reader of its stdout goes away
    (``python -m bench.run status table2 | head -1``): no message and no traceback, exit code 141 as for a Unix tool
    ended by SIGPIPE."""
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)    # the interpreter's last flush would fail again
        os.dup2(devnull, sys.stdout.fileno())
        code = BROKEN_PIPE_RC
    sys.exit(code)


def forget_unhandled_interrupt() -> None:
    """Clear CPython's "unhandled KeyboardInterrupt" flag after we handled the interrupt.

    CPython 3.11 sets it when a KeyboardInterrupt leaves code run by ``exec(text, globals, locals)``
    (``dataclasses`` builds every ``__init__`` so: a Ctrl-C landing in an import sets it) even when an
    outer ``except`` handles it; ``python -m`` then ends the process by SIGINT (``returncode`` -2)
    instead of the exit code asked for. Without the flag (other versions) this does nothing.
    """
    try:
        import ctypes

        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (AttributeError, ValueError, OSError, ImportError):
        pass


class UsageError(ValueError):
    """Bad input: printed as one line, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments give one line naming the bad value and what is allowed, exit code 2."""

    def error(self, message):
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


# ---------------------------------------------------------------- files read and written by the tools
from core.io import JSONFileError as InputError  # noqa: E402  (a file that cannot be used as input; one line)


class OutputError(ValueError):
    """A path that cannot be written; one line ``cannot write PATH: reason``."""


# one implementation of reading JSON safely, in the lowest layer (core.io); re-exported here for the tools
from core.io import (  # noqa: E402,F401
    MAX_JSON_BYTES,
    MAX_JSON_DEPTH,
    json_depth,
    os_reason,
    parse_json_bytes,
    read_json,
)


def read_json_or_none(path, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH):
    """``(data, None)``, or ``(None, one-line reason)`` for a missing, unreadable or damaged file: for a store
    that reports such a record as corrupt by path and goes on."""
    try:
        return read_json(path, "record", max_bytes, max_depth), None
    except InputError as exc:
        return None, str(exc)


@contextmanager
def writing(path):
    """Turn an ``OSError`` raised while writing ``path`` into ``OutputError("cannot write PATH: reason")``."""
    try:
        yield
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {os_reason(exc)}") from None
    except ValueError as exc:
        if "null byte" in str(exc):
            raise OutputError(f"cannot write {str(path)!r}: a NUL byte is not allowed in a path") from None
        raise


def check_output_dir(path, create: bool = True) -> Path:
    """Make ``path`` (a folder) if needed and check a file can be created in it, before any work starts;
    one line ``cannot write PATH: reason`` (read-only, permission, a parent that is a file, disk full) if not.
    ``create=False`` creates nothing: it probes the nearest folder that exists (a later error in the input then
    leaves no trace)."""
    path = Path(path)
    with writing(path):
        probe_dir = path
        if create:
            path.mkdir(parents=True, exist_ok=True)
        else:
            while not probe_dir.exists() and probe_dir != probe_dir.parent:
                probe_dir = probe_dir.parent
            if not probe_dir.is_dir():
                raise NotADirectoryError(20, "Not a directory", str(probe_dir))
        fd, probe = tempfile.mkstemp(dir=probe_dir, prefix=".write-check.", suffix=".tmp")
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    return path


def write_text_atomic(path, text: str) -> None:
    """``core.io.atomic_write_text`` with its errors as one-line :class:`OutputError`s (nothing half-written)."""
    from core.io import atomic_write_text

    with writing(path):
        atomic_write_text(Path(path), text)


# ---------------------------------------------------------------- config values
def config_number(value, key: str, check):
    """A number from a JSON config file for ``key``: a JSON number (not a string, not a bool), then ``check``
    (e.g. :func:`lam`); ``-inf`` may be written as the string "-inf" only where ``check`` is :func:`alpha`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if not (check is alpha and value in ("-inf", "-Infinity")):
            raise argparse.ArgumentTypeError(f"{value!r} is a {type(value).__name__}, expected a JSON number")
    return check(str(value))
