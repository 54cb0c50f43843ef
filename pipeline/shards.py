"""`--shard K/N`: split a list of clips deterministically across independent jobs.

A batch scheduler (a SLURM job array, say) runs job K of N on its own machine into the same
store; because every clip is written by exactly one job, the jobs never write the same group.
"""

from __future__ import annotations

from typing import Sequence, TypeVar

from prism.core.errors import InputError

T = TypeVar("T")


def parse_shard(text: str | None) -> tuple[int, int]:
    """Parse `K/N` (0 <= K < N) into (K, N); None means the whole list, (0, 1)."""
    if text is None:
        return 0, 1
    try:
        k_text, n_text = text.split("/")
        k, n = int(k_text), int(n_text)
    except ValueError:
        raise InputError("--shard", f"{text!r} is not K/N (e.g. 0/4)") from None
    if n < 1 or not 0 <= k < n:
        raise InputError("--shard", f"{text!r}: need 0 <= K < N")
    return k, n


def select_shard(items: Sequence[T], shard: tuple[int, int], key=str) -> list[T]:
    """The items of shard (K, N): every N-th item of the list sorted by `key`, starting at K."""
    k, n = shard
    return sorted(items, key=key)[k::n]
