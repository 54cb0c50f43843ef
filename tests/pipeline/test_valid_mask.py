"""The valid mask: the scope's field minus burnt-in overlays, found from a clip's own frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from prism.pipeline.valid_mask import ValidMaskAccumulator

SIZE = 96


def _scene(i: int, rng_texture: np.ndarray) -> np.ndarray:
    """A reddish moving texture (a mucosa stand-in), with a dark lumen-like blob that moves."""
    shifted = np.roll(rng_texture, (2 * i, 3 * i), axis=(0, 1))[:SIZE, :SIZE]
    rgb = np.stack([150 + 0.4 * shifted, 60 + 0.3 * shifted, 45 + 0.2 * shifted], axis=-1)
    cv2.circle(rgb, (40 + i, 50), 10, (15, 8, 6), -1)
    return rgb.clip(0, 255).astype(np.uint8)


def _texture() -> np.ndarray:
    """(2 SIZE, 2 SIZE) float32 smooth noise stretched to 0-255."""
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (2 * SIZE, 2 * SIZE)).astype(np.float32), (0, 0), 3)
    return 255 * (texture - texture.min()) / (texture.max() - texture.min())


def _clip(n: int, moving: bool = True):
    texture = _texture()
    field = np.zeros((SIZE, SIZE), np.uint8)
    cv2.circle(field, (SIZE // 2, SIZE // 2), 44, 1, -1)
    inset = np.zeros((SIZE, SIZE), bool)
    inset[60:84, 10:40] = True
    text = np.zeros((SIZE, SIZE), np.uint8)
    cv2.putText(text, "ID 42", (28, 30), cv2.FONT_HERSHEY_PLAIN, 0.8, 1, 1)
    frames = []
    for i in range(n):
        rgb = _scene(i if moving else 0, texture) * field[..., None]
        rgb[inset] = (18, 165, 136)  # ScopeGuide teal
        rgb[64:80, 20:22] = (30, 40, 40)  # the scope drawing inside the box
        rgb[text != 0] = (235, 235, 235)  # white status text inside the field
        frames.append(rgb)
    return frames, field.astype(bool), inset, text != 0


def _mask(frames):
    acc = ValidMaskAccumulator(SIZE, SIZE)
    for f in frames:
        acc.add(f)
    return acc.finish()


def test_overlays_inside_the_field_are_masked_and_the_scene_is_kept():
    frames, field, inset, text = _clip(20)
    valid, info = _mask(frames)
    assert info["overlays"] == "detected"
    assert valid.dtype == np.uint8 and set(np.unique(valid)) <= {0, 1}
    assert not valid[inset].any()
    assert not valid[text].any()
    assert not valid[~field].any()
    inner = cv2.erode(field.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    overlay_zone = cv2.dilate((inset | text).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    scene = inner & ~overlay_zone
    assert valid[scene].mean() > 0.99  # the dark lumen and the moving texture stay


def test_a_broad_saturated_highlight_that_stays_put_is_scene_not_text():
    """A clipped-white highlight (colourless, bright, unchanged while the scope moves slowly:
    the look of text) is a blob, not strokes: it stays valid while the text beside it is masked.
    The real C3VD frame in tests/pipeline/test_ingest_real.py has such a band."""
    frames, field, inset, text = _clip(20)
    highlight = np.zeros((SIZE, SIZE), np.uint8)
    cv2.ellipse(highlight, (62, 58), (14, 7), 20, 0, 360, 1, -1)  # 14 px thick at 96 px
    highlight = highlight.astype(bool)
    assert not (highlight & (inset | text)).any()
    for frame in frames:
        frame[highlight] = (252, 250, 249)
    valid, info = _mask(frames)
    assert info["overlays"] == "detected"
    assert valid[cv2.erode(highlight.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)].all()
    assert not valid[text].any() and not valid[inset].any()


def test_a_pale_band_static_only_in_thin_strips_is_scene_not_text():
    """A broad pale band (bright, colourless) whose shading moves everywhere but in strips 3 px
    wide, as a pale fold under the light does while the scope moves slowly: the static strips
    alone are as thin as text, but the band they lie in is broad, so all of it stays valid.
    (Judged on the strips alone, they and their bounding box were masked as text.)"""
    frames, field, inset, text = _clip(20)
    band = np.zeros((SIZE, SIZE), np.uint8)
    cv2.ellipse(band, (62, 60), (16, 9), 20, 0, 360, 1, -1)
    band = band.astype(bool)
    strips = band & (np.arange(SIZE)[None, :] % 8 < 3)
    assert not (band & (inset | text)).any()
    yy, xx = np.mgrid[:SIZE, :SIZE]
    for i, frame in enumerate(frames):
        level = (215 + 25 * np.sin(0.5 * (xx + 2 * i) + 0.3 * yy)).astype(np.uint8)  # shading that moves
        frame[band] = np.stack([level + 8, level, level - 4], axis=-1)[band]
        frame[strips] = (250, 246, 242)
    valid, info = _mask(frames)
    assert info["overlays"] == "detected"
    assert valid[cv2.erode(band.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)].all()
    assert not valid[text].any() and not valid[inset].any()


def test_geometric_validity_is_applied():
    frames, field, _, _ = _clip(12)
    geometric = np.ones((SIZE, SIZE), np.uint8)
    geometric[:, :30] = 0
    acc = ValidMaskAccumulator(SIZE, SIZE)
    for f in frames:
        acc.add(f)
    valid, _ = acc.finish(geometric)
    assert not valid[:, :30].any() and valid[:, 40:].any()


def test_a_clip_that_does_not_move_keeps_its_field_without_guessing_overlays():
    frames, field, inset, _ = _clip(20, moving=False)
    valid, info = _mask(frames)
    assert info["overlays"].startswith("skipped")
    assert valid[inset & field].all()  # nothing can tell an overlay from a still scene
    assert valid[0, 0] == valid[0, -1] == valid[-1, -1] == 0  # the black border is still out


def test_too_few_frames_skip_overlay_detection():
    frames, _, _, _ = _clip(3)
    _, info = _mask(frames)
    assert info["overlays"].startswith("skipped: 3 distinct frames")


def test_the_field_is_the_convex_hull_of_every_pixel_of_the_largest_lit_region():
    # Reference: the hull of all the region's pixels (what the boundary-only hull must equal).
    rng = np.random.default_rng(3)
    for _ in range(25):
        lit = np.zeros((80, 90), np.uint8)
        for _ in range(int(rng.integers(1, 5))):
            cv2.ellipse(lit, (int(rng.integers(0, 90)), int(rng.integers(0, 80))),
                        (int(rng.integers(3, 40)), int(rng.integers(3, 40))), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        lit[rng.random(lit.shape) < 0.1] = 0  # holes: the hull fills them
        n, labels, stats, _ = cv2.connectedComponentsWithStats(lit, connectivity=8)
        largest = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
        expected = np.zeros_like(lit)
        cv2.fillConvexPoly(expected, cv2.convexHull(cv2.findNonZero(largest)), 1)
        np.testing.assert_array_equal(ValidMaskAccumulator._field(lit != 0), expected)


def test_an_overlay_in_the_corner_of_a_full_view_is_cut_out_of_field_fraction_as_documented():
    """A view wholly inside the scope's field (every pixel lit) with a ScopeGuide box in its
    corner: field_fraction < 1 (the box and the hull's sliver beside it are cut away), the
    overlay inside the field is overlay_fraction, and the valid share is their difference:
    what `finish` documents (issue 19, section 3: "field_fraction 0.947, valid 0.900")."""
    texture = _texture()
    frames = []
    for i in range(16):
        rgb = _scene(i, texture)
        rgb[:20, :30] = (18, 165, 136)  # a ScopeGuide box in the top-left corner
        frames.append(rgb)
    valid, info = _mask(frames)
    box = 20 * 30 / SIZE ** 2
    assert info["overlays"] == "detected"
    assert 1 - box < info["field_fraction"] < 1.0  # part of the box, not more, is outside the field
    assert 0 < info["overlay_fraction"] < box
    assert valid.mean() == pytest.approx(info["field_fraction"] - info["overlay_fraction"], abs=1e-6)
    assert not valid[:20, :30].any() and valid[25:, 35:].all()
