"""Samples of one clip: triplets (t-k, t, t+k), single frames, or the whole sequence.

- ``triplets``: target frames t whose offsets (-k, 0, +k) all lie inside the clip
  (inside the split scheme's extent); a clip of n frames gives exactly max(0, n - 2k).
  With `skip_frozen`, a triplet any of whose three frames is frozen (repeats the previous
  frame) is left out.
- ``frames``: single frames (EdgeNet training, depth evaluation); with `skip_frozen`,
  frozen frames are left out.
- ``sequence``: every frame of the clip in order (pose evaluation); never thinned.

`max_frames` limits a clip to its first M stored frames (targets and offsets alike), for
quick experiments.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prism.core.errors import InputError
from prism.samplers.clips import ClipInfo
from prism.samplers.splits import SplitPart

KINDS = ("triplets", "frames", "sequence")


def triplet_offsets(interval: int) -> tuple[int, int, int]:
    """The frame offsets of a triplet at `interval`: (-k, 0, k)."""
    if int(interval) < 1:
        raise InputError("--interval", f"{interval} must be >= 1")
    return (-int(interval), 0, int(interval))


@dataclass(frozen=True)
class ClipSamples:
    """The samples one clip contributes to one split, and what was left out and why.

    Attributes:
        clip_id: the clip.
        offsets: frame offsets of every sample of this clip ((0,) for frames and sequence).
        targets: target positions t ([S] int64, increasing).
        candidates: frames the split scheme offered.
        beyond_max_frames: candidates at or past `max_frames`.
        out_of_clip: candidates whose offsets leave the clip (too close to an end).
        frozen: candidates left out because a frame of the sample is frozen.
    """

    clip_id: str
    offsets: tuple[int, ...]
    targets: np.ndarray = field(compare=False)
    candidates: int = 0
    beyond_max_frames: int = 0
    out_of_clip: int = 0
    frozen: int = 0


def sample_clip(
    part: SplitPart,
    clip: ClipInfo,
    kind: str = "triplets",
    interval: int | None = None,
    skip_frozen: bool = False,
    max_frames: int | None = None,
) -> ClipSamples:
    """The samples of `clip` in one split `part` (see module doc for each kind)."""
    if kind not in KINDS:
        raise InputError("--kind", f"{kind!r}; expected one of {', '.join(KINDS)}")
    if kind == "triplets":
        if interval is None:
            raise InputError("--interval", "is required for --kind triplets")
        offsets: tuple[int, ...] = triplet_offsets(interval)
    else:
        offsets = (0,)
    if kind == "sequence" and skip_frozen:
        raise InputError("--skip-frozen", "does not apply to --kind sequence (a sequence keeps every frame)")
    if max_frames is not None and max_frames < 1:
        raise InputError("--max-frames", f"{max_frames} must be >= 1")

    frames = np.asarray(part.frames, dtype=np.int64)
    extent = min(part.extent, clip.n_frames)
    candidates = len(frames)
    beyond = 0
    if max_frames is not None:
        extent = min(extent, max_frames)
        beyond = int(np.count_nonzero(frames >= max_frames))
        frames = frames[frames < max_frames]
    inside = (frames + min(offsets) >= 0) & (frames + max(offsets) < extent)
    out_of_clip = int(np.count_nonzero(~inside))
    frames = frames[inside]
    n_frozen = 0
    if skip_frozen and clip.frozen and len(frames):
        members = frames[:, None] + np.asarray(offsets, dtype=np.int64)[None, :]
        hit = np.isin(members, np.fromiter(clip.frozen, dtype=np.int64)).any(axis=1)
        n_frozen = int(np.count_nonzero(hit))
        frames = frames[~hit]
    return ClipSamples(clip.clip_id, offsets, frames, candidates, beyond, out_of_clip, n_frozen)
