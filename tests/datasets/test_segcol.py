"""SegCol's tool labels (127-129) mask the instrument (issue 19, section 3): a static bright
instrument was boxed out as a burnt-in overlay, taking tissue with it; with its labels it is
left out pixel for pixel and never becomes an overlay."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from prism.datasets.segcol import enumerate_clips
from prism.pipeline.ingest import IngestOptions, run_ingest
from prism.pipeline.store import Store
from prism.pipeline.valid_mask import ValidMaskAccumulator

SIZE = 64


def _frames(n: int = 16, size: int = SIZE) -> tuple[list[np.ndarray], np.ndarray]:
    """A reddish moving texture filling the frame, with a static bright grey instrument: a
    thick bar that fills its bounding box (an overlay rule would box it)."""
    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (2 * size, 2 * size)).astype(np.float32), (0, 0), 2)
    texture = 255 * (texture - texture.min()) / (texture.max() - texture.min())
    tool = np.zeros((size, size), np.uint8)
    s = size / 64
    cv2.line(tool, (int(4 * s), int(44 * s)), (int(30 * s), int(40 * s)), 1, max(1, int(s)))
    frames = []
    for i in range(n):
        t = np.roll(texture, (3 * i, 2 * i), axis=(0, 1))[:size, :size]
        rgb = np.stack([150 + 0.4 * t, 60 + 0.3 * t, 45 + 0.2 * t], axis=-1).clip(0, 255).astype(np.uint8)
        rgb[tool != 0] = (215, 215, 212)
        frames.append(rgb)
    return frames, tool


def _mask(frames, tool=None):
    acc = ValidMaskAccumulator(SIZE, SIZE)
    for f in frames:
        acc.add(f, tool)
    return acc.finish()


def test_a_labelled_static_instrument_is_masked_pixel_for_pixel_not_boxed_with_tissue():
    frames, tool = _frames()
    unlabelled, info = _mask(frames)
    lost = (unlabelled == 0) & (tool == 0)
    assert info["overlay_fraction"] > 0 and lost.sum() > tool.sum() // 2  # tissue boxed out with it
    labelled, info = _mask(frames, tool)
    np.testing.assert_array_equal(labelled, (tool == 0).astype(np.uint8))
    assert info["overlay_fraction"] == 0 and info["tool_fraction"] == pytest.approx(tool.mean(), abs=1e-6)
    assert info["tool_min_share"] == 0.5


def test_a_tool_labelled_in_few_frames_is_kept_and_never_an_overlay():
    frames, tool = _frames()
    acc = ValidMaskAccumulator(SIZE, SIZE)
    for k, f in enumerate(frames):
        acc.add(f, tool if k < 4 else np.zeros_like(tool))  # a tool in 4 of 16 frames: not masked
    valid, info = acc.finish()
    assert valid.all() and info["tool_fraction"] == 0.0


def _segcol(root: Path, frames, tool, value: int) -> Path:
    clip = root / "train" / "Seq_015_42000"
    (clip / "imgs").mkdir(parents=True)
    (clip / "segm_maps").mkdir()
    for k, rgb in enumerate(frames):
        cv2.imwrite(str(clip / "imgs" / f"frame_{k:04d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        label = np.where(tool != 0, value, 0).astype(np.uint8)
        label[5, 5:20] = 255  # a fold edge
        cv2.imwrite(str(clip / "segm_maps" / f"Seq_015_42000_segm_map_{k}.png"), label)
    return root


@pytest.mark.parametrize("value", [127, 128, 129])
def test_segcol_ingest_masks_the_labelled_tool_and_keeps_the_edges(tmp_path, value):
    frames, tool = _frames(size=128)
    root = _segcol(tmp_path / "raw", frames, tool, value)
    sources, _ = enumerate_clips(root)
    summary = run_ingest(sources, tmp_path / "s.zarr", IngestOptions(size=SIZE))
    assert summary.ok, [r.message for r in summary.results]
    clip = Store(tmp_path / "s.zarr").clip("segcol-Seq_015_42000")
    stored_tool = cv2.resize(tool.astype(np.float32), (SIZE, SIZE), interpolation=cv2.INTER_AREA) > 0  # max-pooled, as labels
    valid = clip.read("valid")
    assert not valid[stored_tool].any() and valid[~stored_tool].all()
    assert clip.attrs["valid_mask"]["overlay_fraction"] == 0
    assert clip.read("edge_label", 0)[2].any()  # the 255 fold edge, not the tool, is the label
    assert not clip.read("edge_label", 0)[stored_tool].any()
