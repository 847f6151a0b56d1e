"""Argument types the experiment scripts share, so a bad size fails at parse time with one message."""

from __future__ import annotations

import argparse


def _bounded_int(lowest: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < lowest:
            raise argparse.ArgumentTypeError(f"must be >= {lowest}, got {value}")
        return value

    return parse


positive_int = _bounded_int(1)
"""argparse `type=` for sizes and counts: an int >= 1 ("argument --batch: must be >= 1, got 0")."""

non_negative_int = _bounded_int(0)
"""argparse `type=` for counts where 0 means "off": an int >= 0."""
