"""Checks shared by the options of every prism command line (prism-data, prism-eval, prism-train).

`float("nan")`, `float("inf")` and `float("1e309")` are all valid Python floats, so a float
option takes them unless told otherwise, and a bound such as `min=0` lets `inf` through. A
non-finite learning rate, motion target or depth range never means anything: it only turns
the numbers downstream into NaN. Every float option therefore carries `callback=finite`::

    speed: float = typer.Option(None, "--speed", min=0.0, callback=finite)

which refuses such a value as a usage error: one `error: Invalid value for '--speed': expected
a finite number, got inf` line and exit code 2 (the error policy of `prism.cli.app`).
"""

from __future__ import annotations

import math

import typer

__all__ = ["finite", "is_finite_number"]


def is_finite_number(value: object) -> bool:
    """True for an int or float that is neither NaN nor infinite (bools are not numbers here)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def finite(value):
    """Typer option callback: the value unchanged, or a usage error when it is NaN or infinite.

    `None` (an optional option left out) passes; a list (a repeatable option) is checked item
    by item.
    """
    items = value if isinstance(value, (list, tuple)) else [value]
    for item in items:
        if item is not None and not is_finite_number(item):
            raise typer.BadParameter(f"expected a finite number, got {item}")
    return value
