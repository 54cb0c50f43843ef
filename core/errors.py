"""Typed errors a user can act on, and `plural` for the counts in messages.

Library code raises these; the command lines turn them into one clear line on stderr and a
non-zero exit. Every message names the file (or option) and what was expected, so the user
can fix the input without reading a traceback.
"""

from __future__ import annotations

from pathlib import Path


class PrismError(Exception):
    """Base class of every error the CLI reports as one line (exit code 2)."""


class InputError(PrismError):
    """A file or option does not hold what was expected.

    Args:
        source: the file, folder or option at fault.
        problem: what is wrong and what was expected, as one sentence.
    """

    def __init__(self, source: str | Path, problem: str):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


class ShapeError(PrismError, ValueError):
    """An array has the wrong shape: names the argument, the expected and the actual shape."""

    def __init__(self, name: str, expected: str, actual: tuple[int, ...]):
        super().__init__(f"{name}: expected shape {expected}, got {tuple(actual)}")


def check_last_dim(name: str, array, size: int) -> None:
    """Raise ShapeError unless `array.shape[-1] == size` (the kornia-style shape check)."""
    shape = tuple(array.shape)
    if len(shape) == 0 or shape[-1] != size:
        raise ShapeError(name, f"(..., {size})", shape)


def plural(n: int, noun: str, many: str | None = None) -> str:
    """`n` and `noun` as a message says them: "1 clip", "0 clips", "28 triplets".

    Args:
        n: the count.
        noun: the singular.
        many: the plural where it is not `noun + "s"` ("entries").
    """
    return f"{n} {noun if n == 1 else many or noun + 's'}"
