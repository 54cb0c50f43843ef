"""`prism-data sample` as a library call: store + options -> Manifest + summary.

The steps, each in its own module: read the clips (`clips`), choose each clip's interval
(`intervals`), drop clips below `min_motion` (`motion`), split (`splits`), sample each clip
(`triplets`), and assemble the manifest (`prism.manifests.schema`). Everything is a pure
function of the store and the options, so the same store and options give the same
manifest, byte for byte.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from prism.manifests.schema import SPLIT_NAMES, ClipEntry, Manifest, store_record
from prism.manifests.splits import SPLITS
from prism.core.errors import InputError, plural
from prism.core.paths import default_manifest_dir
from prism.pipeline.store import Store
from prism.core.version import __version__
from prism.samplers.clips import ClipInfo, store_clip_infos
from prism.samplers.intervals import AUTO, IntervalSpec, parse_interval, resolve_intervals
from prism.samplers.motion import motion_at
from prism.samplers.splits import SCHEMES, SplitAssignment, assign_splits
from prism.samplers.triplets import KINDS, ClipSamples, sample_clip, triplet_offsets

log = logging.getLogger(__name__)

COMMAND = "prism-data sample"


@dataclass(frozen=True)
class SampleOptions:
    """What `prism-data sample` was asked for (recorded in the manifest's created_with).

    Attributes:
        interval: "10", "hyperkvasir=1,c3vd=10", "auto", ... (triplets only; see intervals).
        split: "train", "val", "test" or "all".
        datasets: only clips of these datasets (empty: all).
        scheme: "video", "prism" or "dataset" (see splits).
        kind: "triplets", "frames" or "sequence".
        modalities: store arrays every frame of the run needs.
        max_frames: use only the first M stored frames of each clip.
        skip_frozen: leave out samples with a frozen frame (triplets, frames).
        min_motion: leave out clips whose median motion at their interval is below this (px).
        target_motion: the motion `--interval auto` aims for (px).
        seed: seed of the video scheme's hash.
        val_fraction, test_fraction: shares of videos in val and test (video scheme).
        allow_test_clips_in_train: let the scheme place official test clips (C3VD's test
            sequences, ...) in any split; without it they stay in test (see splits). Recorded in
            the manifest, where prism-train looks for it before training on such clips.
    """

    interval: str | None = None
    split: str = "train"
    datasets: tuple[str, ...] = ()
    scheme: str = "video"
    kind: str = "triplets"
    modalities: tuple[str, ...] = ("rgb", "edge", "lum")
    max_frames: int | None = None
    skip_frozen: bool = False
    min_motion: float | None = None
    target_motion: float | None = None
    seed: int = 0
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    allow_test_clips_in_train: bool = False

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["datasets"] = sorted(self.datasets)
        data["modalities"] = list(self.modalities)
        return data


@dataclass(frozen=True)
class SampleSummary:
    """What the run produced and what it left out.

    Attributes:
        split: the split written.
        clips_by_dataset: dataset -> clips considered.
        samples_per_split: train/val/test -> samples the same options give in that split.
        clips_per_split: train/val/test -> clips with at least one sample there.
        intervals: dataset -> the intervals its clips use (triplets).
        skipped: reason -> number of frames left out of the written split for it.
        skipped_clips: clip id -> why it contributes nothing at all.
        split_rules: dataset -> which rule gave its clips their split (`SplitAssignment.rules`).
    """

    split: str
    clips_by_dataset: dict[str, int]
    samples_per_split: dict[str, int]
    clips_per_split: dict[str, int]
    intervals: dict[str, list[int]] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    skipped_clips: dict[str, str] = field(default_factory=dict)
    split_rules: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """The summary as lines of text for the terminal."""
        clips = ", ".join(f"{d} {n}" for d, n in sorted(self.clips_by_dataset.items()))
        out = [f"clips: {sum(self.clips_by_dataset.values())} ({clips})"]
        if self.intervals:
            out.append("intervals: " + ", ".join(f"{d} {'/'.join(map(str, ks))}" for d, ks in sorted(self.intervals.items())))
        per_split = ", ".join(
            f"{s} {self.samples_per_split.get(s, 0)} ({plural(self.clips_per_split.get(s, 0), 'clip')})" for s in SPLITS
        )
        out.append(f"samples per split: {per_split}; written: {self.split}")
        for dataset, rule in sorted(self.split_rules.items()):
            out.append(f"split of {dataset}: {rule}")
        for reason, count in sorted(self.skipped.items()):
            if count:
                out.append(f"skipped {plural(count, 'frame')}: {reason}")
        for clip_id, reason in sorted(self.skipped_clips.items()):
            out.append(f"skipped clip {clip_id}: {reason}")
        return out


@dataclass(frozen=True)
class SampleResult:
    manifest: Manifest
    summary: SampleSummary


def _check_options(options: SampleOptions) -> None:
    if options.kind not in KINDS:
        raise InputError("--kind", f"{options.kind!r}; expected one of {', '.join(KINDS)}")
    if options.scheme not in SCHEMES:
        raise InputError("--scheme", f"{options.scheme!r}; expected one of {', '.join(SCHEMES)}")
    if options.split not in SPLIT_NAMES:
        raise InputError("--split", f"{options.split!r}; expected one of {', '.join(SPLIT_NAMES)}")
    if options.kind == "triplets" and not options.interval:
        raise InputError("--interval", "is required for --kind triplets (e.g. --interval 10)")
    if options.kind != "triplets":
        for name, value in (("--interval", options.interval), ("--min-motion", options.min_motion), ("--target-motion", options.target_motion)):
            if value is not None:
                raise InputError(name, f"applies to --kind triplets only, not {options.kind}")
    if options.kind == "sequence" and options.skip_frozen:
        raise InputError("--skip-frozen", "does not apply to --kind sequence (a sequence keeps every frame)")
    if not options.modalities or any(not m for m in options.modalities):
        raise InputError("--modalities", f"{','.join(options.modalities)!r}; expected names such as rgb,edge,lum")
    if options.max_frames is not None and options.max_frames < 1:
        raise InputError("--max-frames", f"{options.max_frames} must be >= 1")
    if options.min_motion is not None and options.min_motion < 0:
        raise InputError("--min-motion", f"{options.min_motion} must be >= 0 pixels")


def _select_clips(store: Store, options: SampleOptions) -> list[ClipInfo]:
    clips = store_clip_infos(store)
    if not clips:
        raise InputError(store.path, "holds no complete clip; run `prism-data ingest` first")
    if options.datasets:
        present = sorted({c.dataset for c in clips})
        unknown = sorted(set(options.datasets) - set(present))
        if unknown:
            raise InputError("--dataset", f"{', '.join(unknown)}: no clips of that dataset in {store.path} (it has {', '.join(present)})")
        clips = [c for c in clips if c.dataset in options.datasets]
    return clips


def _motion_filter(clips: Sequence[ClipInfo], intervals: dict[str, int], min_motion: float) -> tuple[list[ClipInfo], dict[str, str]]:
    kept, skipped, no_stats = [], {}, []
    for clip in clips:
        motion = motion_at(clip.motion, intervals[clip.clip_id])
        if motion is None:
            no_stats.append(clip.clip_id)
        elif motion < min_motion:
            skipped[clip.clip_id] = (
                f"median motion {motion:.2f} px at interval {intervals[clip.clip_id]} is below --min-motion {min_motion:g}"
            )
        else:
            kept.append(clip)
    if no_stats:
        shown = ", ".join(no_stats[:5]) + (f" and {len(no_stats) - 5} more" if len(no_stats) > 5 else "")
        raise InputError("--min-motion", f"clip(s) {shown} have no motion statistics; run `prism-data stats` first")
    return kept, skipped


def _sample_split(
    assignment: SplitAssignment, split: str, clips: dict[str, ClipInfo], intervals: dict[str, int] | None, options: SampleOptions
) -> dict[str, ClipSamples]:
    out = {}
    for clip_id, part in sorted(assignment.for_split(split).items()):
        interval = intervals[clip_id] if intervals is not None else None
        out[clip_id] = sample_clip(part, clips[clip_id], options.kind, interval, options.skip_frozen, options.max_frames)
    return out


def _clip_entry(clip: ClipInfo) -> ClipEntry:
    K = clip.attrs.get("K")
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        K = None
    if K is None or K.shape != (3, 3):
        raise InputError(f"clip {clip.clip_id}", "has no 3x3 intrinsics attr K; re-ingest it")
    fps = clip.attrs.get("fps")
    return ClipEntry(
        dataset=clip.dataset,
        n_frames=clip.n_frames,
        K=tuple(tuple(float(v) for v in row) for row in K),
        fps=None if fps is None else float(fps),
    )


def build_manifest(store: Store | str | Path, options: SampleOptions, command: str = COMMAND) -> SampleResult:
    """Sample `store` as `options` ask; returns the manifest (not yet saved) and a summary.

    Raises InputError (or StoreError) on bad options, an empty or missing store, missing
    statistics for auto/min-motion, or clips lacking a requested modality. An empty result
    is not an error here: the caller decides (the CLI refuses to write it).
    """
    _check_options(options)
    if not isinstance(store, Store):
        store = Store(store)
    clips = _select_clips(store, options)
    by_id = {c.clip_id: c for c in clips}

    spec: IntervalSpec | None = None
    intervals: dict[str, int] | None = None
    if options.kind == "triplets":
        spec = parse_interval(options.interval)
        if options.target_motion is not None and not spec.uses_auto:
            raise InputError("--target-motion", "applies to --interval auto only")
        intervals = resolve_intervals(spec, clips, options.target_motion)

    skipped_clips: dict[str, str] = {}
    usable = list(clips)
    if options.min_motion is not None:
        usable, skipped_clips = _motion_filter(usable, intervals, options.min_motion)

    assignment = assign_splits(
        usable, options.scheme, options.seed, options.val_fraction, options.test_fraction, options.allow_test_clips_in_train
    )
    skipped_clips.update({c: f"not in any split: {why}" for c, why in assignment.unassigned.items()})

    per_split = {s: _sample_split(assignment, s, by_id, intervals, options) for s in SPLITS}
    written = per_split[options.split] if options.split in SPLITS else _sample_split(assignment, "all", by_id, intervals, options)

    skipped = {
        "too close to a clip end for the interval": sum(s.out_of_clip for s in written.values()),
        "a frame of the sample is frozen (--skip-frozen)": sum(s.frozen for s in written.values()),
        "beyond --max-frames": sum(s.beyond_max_frames for s in written.values()),
    }
    if options.scheme == "prism":
        skipped["dropped by the prism rule in any split (first and last frame, source index above 926)"] = assignment.dropped_frames
    for clip_id, samples in written.items():
        if not len(samples.targets) and samples.candidates:
            n = min(by_id[clip_id].n_frames, options.max_frames or by_id[clip_id].n_frames)
            if samples.out_of_clip == samples.candidates - samples.beyond_max_frames and intervals is not None:
                skipped_clips[clip_id] = f"{n} frames are too few for interval {intervals[clip_id]}"
            else:
                skipped_clips[clip_id] = "every candidate frame was left out (see the counts above)"

    with_samples = {c: s for c, s in written.items() if len(s.targets)}
    lacking = {
        m: [c for c in sorted(with_samples) if not store.clip(c).has(m)] for m in options.modalities
    }
    lacking = {m: cs for m, cs in lacking.items() if cs}
    if lacking:
        m, cs = next(iter(lacking.items()))
        shown = ", ".join(cs[:5]) + (f" and {len(cs) - 5} more" if len(cs) > 5 else "")
        hint = "run `prism-data maps` first" if m in ("edge", "lum") else "choose --modalities the store has"
        raise InputError("--modalities", f"clip(s) {shown} of {store.path} have no complete {m!r} array; {hint}")

    offsets_by_clip = {c: s.offsets for c, s in with_samples.items()}
    shared = set(offsets_by_clip.values())
    top_offsets = next(iter(shared)) if len(shared) == 1 else (None if shared else _empty_offsets(options))
    entries = {}
    for clip_id in sorted(with_samples):
        entry = _clip_entry(by_id[clip_id])
        if top_offsets is None:
            entry = ClipEntry(entry.dataset, entry.n_frames, entry.K, entry.fps, offsets_by_clip[clip_id])
        entries[clip_id] = entry
    samples = tuple((c, int(t)) for c in sorted(with_samples) for t in with_samples[c].targets.tolist())

    created_options = options.to_dict()
    if spec is not None:
        created_options["interval"] = spec.text
    manifest = Manifest(
        kind=options.kind,
        store_path=Path(os.path.abspath(store.path)),
        **store_record(store, entries, options.modalities),
        frame_offsets=top_offsets,
        modalities=tuple(options.modalities),
        split=options.split,
        clips=entries,
        samples=samples,
        created_with={
            "version": __version__,
            "command": command,
            "options": created_options,
            "split_rules": dict(sorted(assignment.rules.items())),
        },
    )

    used_intervals: dict[str, set[int]] = {}
    if intervals is not None:
        for clip_id in with_samples:
            used_intervals.setdefault(by_id[clip_id].dataset, set()).add(intervals[clip_id])
    summary = SampleSummary(
        split=options.split,
        clips_by_dataset=_count_by_dataset(clips),
        samples_per_split={s: sum(len(x.targets) for x in per_split[s].values()) for s in SPLITS},
        clips_per_split={s: sum(1 for x in per_split[s].values() if len(x.targets)) for s in SPLITS},
        intervals={d: sorted(ks) for d, ks in used_intervals.items()},
        skipped=skipped,
        skipped_clips=skipped_clips,
        split_rules=dict(sorted(assignment.rules.items())),
    )
    return SampleResult(manifest, summary)


def _empty_offsets(options: SampleOptions) -> tuple[int, ...] | None:
    # No samples at all: record the offsets that were asked for, when there is one interval.
    if options.kind != "triplets":
        return (0,)
    spec = parse_interval(options.interval)
    if spec.per_dataset or spec.default in (None, AUTO):
        return None
    return triplet_offsets(int(spec.default))


def _count_by_dataset(clips: Sequence[ClipInfo]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for clip in clips:
        counts[clip.dataset] = counts.get(clip.dataset, 0) + 1
    return dict(sorted(counts.items()))


def default_manifest_name(options: SampleOptions) -> str:
    """<datasets>_<interval or kind>[_<scheme>]_<split>.json, e.g. "c3vd_k10_train.json".

    Intervals appear as given ("k10", "k5-c3vd10", "kauto-3px"); the scheme only when it is
    not the default video scheme; frames and sequence manifests name their kind instead.
    """
    datasets = "+".join(sorted(options.datasets)) if options.datasets else "all"
    if options.kind == "triplets":
        spec = parse_interval(options.interval)
        what = "k" + spec.text.replace("=", "").replace(",", "-")
        if spec.uses_auto and options.target_motion is not None:
            what += f"-{options.target_motion:g}px"
    else:
        what = options.kind
    parts = [datasets, what] + ([options.scheme] if options.scheme != "video" else []) + [options.split]
    return re.sub(r"[^A-Za-z0-9_.+-]", "-", "_".join(parts)) + ".json"


def default_manifest_path(options: SampleOptions) -> Path:
    """Where `prism-data sample` writes without --out: <data dir>/manifests/<default name>."""
    return default_manifest_dir() / default_manifest_name(options)
