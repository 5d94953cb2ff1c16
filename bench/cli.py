"""Argument checks shared by the command-line tools: each bad value gives one line naming it and
what is allowed, and exit code 2."""

from __future__ import annotations

import argparse
import math
import sys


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
