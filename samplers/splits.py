"""Split schemes: which frames of which clips belong to train, val and test.

Official splits first, under every scheme: a clip whose dataset gives it a split (clip attr
"split", e.g. C3VD's paper split or SegCol's train/valid, or the canonical split of its name,
`prism.manifests.splits.official_split`) keeps that split whole, whatever `--scheme` says.
The scheme's own rule below places only the clips without one (the videos of datasets that
define no split: Hyper-Kvasir, EndoMapper, a video folder). The same holds for ``prism``: the
paper applied its frame-level rule to Hyper-Kvasir, which has no official split, and a C3VD or
SegCol clip sampled with it stays in its own split rather than being cut by frame position.
`--allow-test-clips-in-train` (``allow_test_clips_in_train``) is the one exception: official
*test* clips are then placed by the scheme's rule like any other clip (official train and val
clips still keep theirs), and the manifest records that it was asked for. Each assignment says,
per dataset, which rule gave its clips their split (`SplitAssignment.rules`).

Three schemes (`--scheme`):

- ``video`` (default): whole source videos go to one split, so no video straddles two splits
  and neighbouring frames never leak from train into evaluation. Within each dataset the
  videos are ranked by a seeded hash, sha256("<seed>/<dataset>/<video>"); the first
  round(n * test_fraction) are test, the next round(n * val_fraction) val, the rest train
  (rounding half up; with 3 or more videos each of val and test gets at least one and train
  keeps at least one). The same seed and videos always give the same split, and adding a
  video moves at most the videos at the two cut points.
- ``dataset``: the split the dataset records in clip attr "split" (C3VD's paper split,
  SegCol's train/valid -> train/val); a C3VD clip without the attr gets the canonical split
  of its sequence name (`prism.datasets.c3vd.paper_split`). Clips with no split are left
  out and reported.
- ``prism``: the PRISM paper's Hyper-Kvasir split, reproduced exactly. It is frame-level and
  sequential, so videos straddle splits and neighbouring frames leak across them: use it to
  reproduce the paper, not to measure generalisation. Per dataset:

  1. each clip keeps the stored frames whose source index is <= 926 (the reference deleted
     frames above index 926 from disk), then drops the first and the last of those (the
     reference never used a frame without both temporal neighbours);
  2. the kept frames of all clips are concatenated, clips in the paper's video order
     (`prism.datasets.hyperkvasir.paper_video_order()`) and then any other clip by id;
  3. of the N concatenated frames, the first floor(96 N / 100) are train+val and the other
     N - floor(96 N / 100) are test (the test share is 4% rounded up); of the M train+val
     frames the first floor(9 M / 10) are train and the rest val (val is 10% rounded up).
     Integer arithmetic, no floating point: for the paper's N = 19,649 this gives the
     paper's train 16,976 / val 1,887 / test 786.

A scheme yields, per split and clip, the candidate target frames and the clip's extent (the
frames a triplet's neighbours may use); the samplers in `prism.samplers.triplets` then apply
the interval and the frozen-frame rule.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from prism.datasets import hyperkvasir
from prism.manifests.splits import SPLITS, official_split
from prism.core.errors import InputError, plural
from prism.samplers.clips import ClipInfo

log = logging.getLogger(__name__)

SCHEMES = ("video", "prism", "dataset")
#: The reference kept source frames 0..926 of each video.
PRISM_LAST_SOURCE_INDEX = 926
PRISM_TEST_PERCENT = 4
PRISM_VAL_PERCENT = 10


@dataclass(frozen=True)
class SplitPart:
    """The frames of one clip in one split.

    Attributes:
        clip_id: the clip.
        frames: candidate target positions in this split ([F] int64, sorted, unique).
        extent: a sample's frames (target and offsets) must lie in [0, extent); the clip's
            length, or less when the scheme drops the clip's tail (prism's cap at index 926).
    """

    clip_id: str
    frames: np.ndarray = field(compare=False)
    extent: int


@dataclass(frozen=True)
class SplitAssignment:
    """The outcome of a scheme.

    Attributes:
        scheme: its name.
        parts: split name -> clip id -> SplitPart (only clips with frames in that split).
        unassigned: clip id -> why the scheme put it in no split.
        dropped_frames: frames the scheme itself leaves out (prism: first, last, above 926).
        rules: dataset -> which rule gave its clips their split, as a phrase for the summary
            and the manifest (e.g. "official split (3 clips)", "video hash, seed 0 (31 clips)").
    """

    scheme: str
    parts: dict[str, dict[str, SplitPart]]
    unassigned: dict[str, str] = field(default_factory=dict)
    dropped_frames: int = 0
    rules: dict[str, str] = field(default_factory=dict)

    def for_split(self, split: str) -> dict[str, SplitPart]:
        """Clip id -> part for one split, or for "all" (the union of train, val and test)."""
        if split in SPLITS:
            return dict(self.parts.get(split, {}))
        if split != "all":
            raise InputError("--split", f"{split!r}; expected one of {', '.join(SPLITS)} or all")
        merged: dict[str, list[SplitPart]] = {}
        for name in SPLITS:
            for clip_id, part in self.parts.get(name, {}).items():
                merged.setdefault(clip_id, []).append(part)
        return {
            clip_id: SplitPart(
                clip_id,
                np.unique(np.concatenate([p.frames for p in parts])),
                max(p.extent for p in parts),
            )
            for clip_id, parts in merged.items()
        }


def _whole(clip: ClipInfo) -> SplitPart:
    return SplitPart(clip.clip_id, np.arange(clip.n_frames, dtype=np.int64), clip.n_frames)


def _by_clip_split(scheme: str, clips: Sequence[ClipInfo], split_of: dict[str, str], unassigned=None) -> SplitAssignment:
    parts: dict[str, dict[str, SplitPart]] = {name: {} for name in SPLITS}
    for clip in clips:
        if clip.clip_id in split_of:
            parts[split_of[clip.clip_id]][clip.clip_id] = _whole(clip)
    return SplitAssignment(scheme, parts, dict(unassigned or {}))


# --- video -------------------------------------------------------------------------------------


def _share(n: int, fraction: float) -> int:
    count = int(n * fraction + 0.5)  # half up, not Python's half-to-even
    if n >= 3 and fraction > 0:
        count = max(1, count)
    return count


def _video_rank_key(seed: int, dataset: str, video: str) -> str:
    return hashlib.sha256(f"{seed}/{dataset}/{video}".encode()).hexdigest()


def video_split(
    clips: Sequence[ClipInfo], seed: int = 0, val_fraction: float = 0.1, test_fraction: float = 0.1
) -> SplitAssignment:
    """Whole videos to train/val/test by a seeded hash ranking, per dataset (see module doc)."""
    if not (0 <= val_fraction < 1 and 0 <= test_fraction < 1 and val_fraction + test_fraction < 1):
        raise InputError("split fractions", f"val {val_fraction} and test {test_fraction} must be in [0, 1) and sum below 1")
    split_of_video: dict[tuple[str, str], str] = {}
    datasets = sorted({c.dataset for c in clips})
    for dataset in datasets:
        videos = sorted({c.video for c in clips if c.dataset == dataset})
        ranked = sorted(videos, key=lambda v: _video_rank_key(seed, dataset, v))
        n = len(ranked)
        n_test = _share(n, test_fraction)
        n_val = _share(n, val_fraction)
        while n >= 1 and n_test + n_val > n - 1 and (n_test or n_val):
            # Keep at least one training video: take from the larger of val and test.
            if n_val >= n_test and n_val:
                n_val -= 1
            else:
                n_test -= 1
        for i, video in enumerate(ranked):
            split = "test" if i < n_test else "val" if i < n_test + n_val else "train"
            split_of_video[(dataset, video)] = split
    split_of = {c.clip_id: split_of_video[(c.dataset, c.video)] for c in clips}
    return _by_clip_split("video", clips, split_of)


# --- dataset -----------------------------------------------------------------------------------


def clip_official_split(clip: ClipInfo) -> str | None:
    """The split clip's dataset gives it (attr "split", else its canonical split), or None."""
    return official_split(clip.dataset, clip.clip_id, {"split": clip.split, "source": clip.attrs.get("source", "")})


def dataset_split(clips: Sequence[ClipInfo]) -> SplitAssignment:
    """The split each dataset records (clip attr "split"), C3VD's canonical one as a fallback."""
    split_of: dict[str, str] = {}
    unassigned: dict[str, str] = {}
    for clip in clips:
        split = clip_official_split(clip)
        if split is None:
            unassigned[clip.clip_id] = f"dataset {clip.dataset!r} records no split for it"
        else:
            split_of[clip.clip_id] = split
    assignment = _by_clip_split("dataset", clips, split_of, unassigned)
    rules = _split_rules(clips, set(split_of), set(), "none recorded ({} left out)")
    return SplitAssignment("dataset", assignment.parts, assignment.unassigned, 0, rules)


def _split_rules(clips: Sequence[ClipInfo], kept: set[str], released: set[str], rest: str,
                 rule: str = "") -> dict[str, str]:
    """Dataset -> which rule gave its clips their split, for the summary and the manifest.

    Args:
        kept: clips that keep their official split.
        released: official test clips that `rule` placed (--allow-test-clips-in-train).
        rest: the phrase of the other clips, `{}` standing for their count ("3 clips").
        rule: the scheme's own rule, named for the released clips.
    """
    rules = {}
    for dataset in sorted({c.dataset for c in clips}):
        ids = [c.clip_id for c in clips if c.dataset == dataset]
        n_kept = sum(1 for c in ids if c in kept)
        n_released = sum(1 for c in ids if c in released)
        phrases = [f"official split ({plural(n_kept, 'clip')})"] if n_kept else []
        if n_released:
            phrases.append(f"{rule} for {plural(n_released, 'clip')} of its official test split "
                           "(--allow-test-clips-in-train)")
        if len(ids) - n_kept - n_released:
            phrases.append(rest.format(plural(len(ids) - n_kept - n_released, "clip")))
        rules[dataset] = "; ".join(phrases)
    return rules


# --- prism -------------------------------------------------------------------------------------


def prism_kept_positions(clip: ClipInfo) -> tuple[np.ndarray, int]:
    """The frames the paper's preparation keeps of one clip, and the clip's extent.

    Returns (positions [F] int64, extent): positions are stored frames whose source index is
    <= 926, less the first and the last of them; extent is the number of stored frames up to
    source index 926 (the frames that existed on the reference's disk).
    """
    on_disk = np.flatnonzero(clip.source_index <= PRISM_LAST_SOURCE_INDEX).astype(np.int64)
    extent = int(on_disk[-1]) + 1 if len(on_disk) else 0
    kept = on_disk[1:-1] if len(on_disk) > 2 else on_disk[:0]
    return kept, extent


def prism_split_sizes(total: int) -> tuple[int, int, int]:
    """(train, val, test) frame counts of the paper's rule for `total` concatenated frames.

    test = total - floor(96 total / 100); val = M - floor(9 M / 10) with M = total - test.
    """
    if total < 0:
        raise ValueError(f"total must be >= 0, got {total}")
    train_val = (100 - PRISM_TEST_PERCENT) * total // 100
    train = (100 - PRISM_VAL_PERCENT) * train_val // 100
    return train, train_val - train, total - train_val


def prism_order(clips: Iterable[ClipInfo]) -> list[ClipInfo]:
    """Clips in the reference's concatenation order: the paper's videos first, in its order."""
    rank = {video: i for i, video in enumerate(hyperkvasir.paper_video_order())}

    def key(clip: ClipInfo):
        video = hyperkvasir.video_id(clip.clip_id) or hyperkvasir.video_id(clip.video)
        return (0, rank[video], clip.clip_id) if video in rank else (1, 0, clip.clip_id)

    return sorted(clips, key=key)


def prism_split(clips: Sequence[ClipInfo]) -> SplitAssignment:
    """The paper's sequential frame-level split (see module doc), per dataset."""
    parts: dict[str, dict[str, SplitPart]] = {name: {} for name in SPLITS}
    dropped = 0
    for dataset in sorted({c.dataset for c in clips}):
        ordered = prism_order(c for c in clips if c.dataset == dataset)
        kept = [prism_kept_positions(c) for c in ordered]
        dropped += sum(c.n_frames - len(k) for c, (k, _) in zip(ordered, kept))
        n_train, n_val, _ = prism_split_sizes(sum(len(k) for k, _ in kept))
        bounds = {"train": (0, n_train), "val": (n_train, n_train + n_val), "test": (n_train + n_val, None)}
        start = 0  # position of the clip's first kept frame in the concatenation
        for clip, (positions, extent) in zip(ordered, kept):
            stop = start + len(positions)
            for name, (lo, hi) in bounds.items():
                hi = stop if hi is None else hi
                a, b = max(lo, start), min(hi, stop)
                if a < b:
                    parts[name][clip.clip_id] = SplitPart(clip.clip_id, positions[a - start : b - start], extent)
            start = stop
    return SplitAssignment("prism", parts, {}, dropped)


def assign_splits(
    clips: Sequence[ClipInfo],
    scheme: str = "video",
    seed: int = 0,
    val_fraction: float = 0.1,
    test_fraction: float = 0.1,
    allow_test_clips_in_train: bool = False,
) -> SplitAssignment:
    """Run split scheme `scheme` ("video", "prism" or "dataset") over `clips`.

    Clips with an official split keep it (see the module doc); the scheme's rule places the
    others. `allow_test_clips_in_train` lets the rule place official test clips too.
    """
    if scheme not in SCHEMES:
        raise InputError("--scheme", f"{scheme!r}; expected one of {', '.join(SCHEMES)}")
    if scheme == "dataset":
        return dataset_split(clips)
    official = {c.clip_id: clip_official_split(c) for c in clips}
    kept = {c: s for c, s in official.items() if s is not None and not (allow_test_clips_in_train and s == "test")}
    rest = [c for c in clips if c.clip_id not in kept]
    if scheme == "video":
        inner = video_split(rest, seed=seed, val_fraction=val_fraction, test_fraction=test_fraction)
        rule = f"video hash, seed {seed}"
    else:
        inner = prism_split(rest)
        rule = "prism frame-level rule"
    parts = {name: dict(inner.parts.get(name, {})) for name in SPLITS}
    for clip in clips:
        if clip.clip_id in kept:
            parts[kept[clip.clip_id]][clip.clip_id] = _whole(clip)
    released = {c for c, split in official.items() if c not in kept and split == "test"}
    rules = _split_rules(clips, set(kept), released, f"{rule} ({{}} without an official split)", rule)
    return SplitAssignment(scheme, parts, dict(inner.unassigned), inner.dropped_frames, rules)
