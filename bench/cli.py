"""Argument checks shared by the command-line tools: each bad value gives one line naming it and
what is allowed, and exit code 2."""

from __future__ import annotations

import argparse
import math
import re
import sys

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


def nonneg_int(text: str) -> int:
    return _int_at_least(text, 0, "non-negative")


def fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number in (0, 1]") from None
    if not (0.0 < v <= 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} is outside (0, 1]")
    return v


def lam(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number in (0, 1)") from None
    if not (0.0 < v < 1.0):
        raise argparse.ArgumentTypeError(f"{text!r} is outside (0, 1)")
    return v


def initial(text: str) -> str:
    if text not in ("dataset", "start"):
        raise argparse.ArgumentTypeError(f"{text!r}: use 'dataset' or 'start'")
    return text


def alpha(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or -inf") from None
    if math.isnan(v) or v == math.inf:
        raise argparse.ArgumentTypeError(f"{text!r}: alpha must be a finite number or -inf")
    return v


class OneLineParser(argparse.ArgumentParser):
    """Bad arguments give one line naming the bad value and what is allowed, exit code 2."""

    def error(self, message):
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
