"""Motion statistics: the measured flow matches known shifts, grows with interval and speed, and
`--interval auto` turns it into per-clip intervals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from prism.pipeline.store import Store
from prism.samplers.build import SampleOptions, build_manifest
from prism.samplers.intervals import closest_interval
from prism.samplers.motion import (
    MotionOptions,
    dataset_motion,
    measured_intervals,
    motion_at,
    motion_from_frames,
    update_store_motion,
    window_starts,
)
from prism.pipeline.plotting import PALETTE, plot_motion
from tests.sampling_stores import moving_texture, write_clip

SPEEDS = {"slow": 0.5, "fast": 2.5}  # pixels per frame


def _medians(motion: dict) -> dict[int, float | None]:
    return {k: s["median"] for k, s in measured_intervals(motion).items()}


@pytest.fixture(scope="module")
def texture_store(tmp_path_factory) -> Path:
    """Two clips of a texture moving at known speeds, with their statistics computed."""
    path = tmp_path_factory.mktemp("motion") / "prism.zarr"
    store = Store(path, mode="a")
    for name, speed in SPEEDS.items():
        frames, valid = moving_texture(40, speed, seed=len(name))
        write_clip(store, name, frames=frames, valid=valid, dataset=f"texture-{name}")
    update_store_motion(path, MotionOptions(pairs=6))
    return path


@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0])
def test_measured_motion_equals_the_known_shift(speed: float):
    frames, valid = moving_texture(36, speed)
    motion = motion_from_frames(lambda idx: frames[idx], 36, valid, frozenset(), MotionOptions(pairs=4))
    for k, stats in measured_intervals(motion).items():
        shift = speed * k
        if shift <= 30:  # the texture has left half the 96 px field of view beyond this
            assert stats["reliable"], (k, stats)
            assert stats["median"] == pytest.approx(shift, rel=0.03, abs=0.03), (k, stats)
    assert motion["scale"] == 1.0 and motion["unit"] == "pixels of the stored image"


def test_motion_is_reported_in_stored_pixels_when_computed_at_reduced_resolution():
    frames, valid = moving_texture(12, 2.0, size=192)
    motion = motion_from_frames(lambda idx: frames[idx], 12, valid, frozenset(), MotionOptions(intervals=(1, 5), pairs=3, max_side=96))
    assert motion["scale"] == 0.5
    assert _medians(motion)[1] == pytest.approx(2.0, rel=0.05)
    assert _medians(motion)[5] == pytest.approx(10.0, rel=0.05)


def test_motion_grows_with_the_interval_and_with_the_speed(texture_store: Path):
    store = Store(texture_store)
    slow, fast = (store.clip(c).attrs["motion"] for c in ("slow", "fast"))
    for motion in (slow, fast):
        reliable = [s["median"] for s in measured_intervals(motion).values() if s["reliable"]]
        assert len(reliable) >= 4 and reliable == sorted(reliable) and reliable[0] < reliable[-1]
    for k, s in measured_intervals(slow).items():
        f = measured_intervals(fast)[k]
        assert f["median"] is None or f["median"] > s["median"], k


def test_pixels_leaving_the_view_make_an_interval_unreliable(texture_store: Path):
    fast = measured_intervals(Store(texture_store).clip("fast").attrs["motion"])
    # 2.5 px/frame for 30 frames is 75 px: most of the 96 px field has left the view.
    assert fast[30]["median"] is None and not fast[30]["reliable"] and fast[30]["lost"] > 0.5
    assert fast[1]["reliable"] and fast[1]["lost"] == 0


def test_interval_auto_picks_a_larger_interval_for_the_slow_clip(texture_store: Path):
    options = SampleOptions(interval="auto", target_motion=5.0, split="all", modalities=("rgb",))
    manifest = build_manifest(texture_store, options).manifest
    assert manifest.interval_for("slow") == 10  # 0.5 px/frame: 5 px at interval 10
    assert manifest.interval_for("fast") == 2  # 2.5 px/frame: 5 px at interval 2
    assert manifest.frame_offsets is None
    assert manifest.samples_per_clip() == {"fast": 40 - 4, "slow": 40 - 20}


def test_min_motion_leaves_out_clips_that_barely_move(texture_store: Path):
    result = build_manifest(texture_store, SampleOptions(interval="1", min_motion=1.0, split="all", modalities=("rgb",)))
    assert set(result.manifest.clips) == {"fast"}
    assert "below --min-motion 1" in result.summary.skipped_clips["slow"]


def test_statistics_are_stored_and_reused_until_the_options_change(texture_store: Path):
    again = update_store_motion(texture_store, MotionOptions(pairs=6))
    assert [r.computed for r in again] == [False, False]
    other = update_store_motion(texture_store, MotionOptions(pairs=5), datasets=("texture-slow",))
    assert [(r.clip_id, r.computed) for r in other] == [("slow", True)]
    assert Store(texture_store).clip("slow").attrs["motion"]["options"]["pairs"] == 5
    update_store_motion(texture_store, MotionOptions(pairs=6), datasets=("texture-slow",))


def test_pairs_with_a_frozen_end_frame_are_skipped():
    frames, valid = moving_texture(30, 1.0)
    frozen = frozenset({10, 11})
    options = MotionOptions(intervals=(1, 4), pairs=30)
    motion = motion_from_frames(lambda idx: frames[idx], 30, valid, frozen, options)
    starts = window_starts(30, 4, 30).tolist()
    for k in (1, 4):
        expected = sum(1 for t in starts if t not in frozen and t + k not in frozen)
        assert measured_intervals(motion)[k]["pairs"] == expected


def test_clip_shorter_than_an_interval_has_no_statistics_for_it():
    frames, valid = moving_texture(6, 1.0)
    motion = motion_from_frames(lambda idx: frames[idx], 6, valid, frozenset(), MotionOptions(pairs=2))
    assert sorted(measured_intervals(motion)) == [1, 2, 5]


def test_motion_at_interpolates_between_measured_intervals():
    motion = {"intervals": {"1": {"median": 1.0}, "5": {"median": 4.0}, "10": {"median": 9.0}, "30": {"median": None}}}
    assert motion_at(motion, 5) == 4.0
    assert motion_at(motion, 3) == pytest.approx(2.5)
    assert motion_at(motion, 20) == 9.0  # beyond the last finite value: a lower bound
    assert motion_at({}, 3) is None


def test_plot_shows_one_line_per_dataset(texture_store: Path, tmp_path: Path):
    store = Store(texture_store)
    summary = dataset_motion([(c.dataset, c.attrs["motion"]) for c in store.clips()])
    assert set(summary) == {"texture-slow", "texture-fast"}
    path = plot_motion(summary, tmp_path / "plots" / "motion.png", target=5.0)
    image = cv2.imread(str(path))
    assert image.shape == (540, 900, 3)
    # The first two palette colours are drawn: one line each.
    for colour in PALETTE[:2]:
        bgr = [int(colour[i:i + 2], 16) for i in (5, 3, 1)]
        assert np.all(image == bgr, axis=-1).sum() > 100, colour
    with pytest.raises(Exception, match="PNG"):
        plot_motion(summary, tmp_path / "motion.jpg")


def test_rendered_colon_motion_grows_with_speed_and_interval():
    synthetic = pytest.importorskip("prism.datasets.synthetic")
    cameras = pytest.importorskip("prism.core.cameras")
    if not all(hasattr(synthetic, n) for n in ("make_scene", "make_path", "render_sequence")):
        pytest.skip("the synthetic renderer is not available")
    scene = synthetic.make_scene(3, length_mm=synthetic.required_length_mm(13, 0.4) + 10)
    camera = cameras.PinholeRadTan(48, 48, 30.0, 30.0, 23.5, 23.5)
    options = MotionOptions(intervals=(1, 2, 5, 10), pairs=2)
    medians = {}
    for speed in (0.1, 0.4):
        path = synthetic.make_path(scene, 13, speed, seed=1)
        frames = list(synthetic.render_sequence(scene, camera, path, seed=2))
        rgb = np.stack([f.rgb for f in frames])
        motion = motion_from_frames(lambda idx: rgb[idx], len(rgb), frames[0].field, frozenset(), options)
        medians[speed] = _medians(motion)
        values = [medians[speed][k] for k in (1, 2, 5, 10)]
        assert values == sorted(values) and values[-1] > 3 * values[0], (speed, values)
    for k in (1, 2, 5, 10):
        assert medians[0.4][k] > medians[0.1][k], k
    slow, fast = ({"intervals": {str(k): {"median": v, "reliable": True} for k, v in medians[s].items()}} for s in (0.1, 0.4))
    target = medians[0.4][2]
    assert closest_interval(slow, target) > closest_interval(fast, target)
