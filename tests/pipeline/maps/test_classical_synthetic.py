"""Classical maps against the synthetic renderer's exact ground truth: fold-edge labels, the true
diffuse shading, and the specular term (so highlights can be told apart from bright wall)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from prism.datasets.synthetic.path import make_path, required_length_mm
from prism.datasets.synthetic.render import RenderedFrame, RenderOptions, render_sequence
from prism.datasets.synthetic.scene import make_scene
from prism.core.cameras import PinholeRadTan
from prism.pipeline.maps.classical import classical_edges, classical_luminance, linearise
from prism.pipeline.maps.edge_quality import edge_f_measure

SIZE = 160
N_FRAMES = 3
SPEED_MM = 4.0
TOLERANCE_PX = 3.0
#: Strong, broad wet sheen: large highlight areas on the folds facing the scope.
STRONG_SPECULAR = RenderOptions(specular=2.0, shininess=8.0)
#: Rendered specular term above which a pixel counts as a highlight (linear units).
HIGHLIGHT = 0.05

# Measured (160 px, 3 px tolerance) on these frames: F 0.47-0.81 (mean ~0.68), random maps 0.15-0.48
# (mean ~0.26); shading r 0.97-0.995; highlight residual <= 0.09 where the unsuppressed value
# channel gives 0.09-0.33. The floors leave room for OpenCV and renderer changes, not for a
# detector that has stopped working.
F_MEAN_FLOOR = 0.55
R_FLOOR = 0.9
RESIDUAL_CEILING = 0.12


def _render(seeds: list[int], options: RenderOptions) -> list[RenderedFrame]:
    camera = PinholeRadTan(SIZE, SIZE, 0.6 * SIZE, 0.6 * SIZE, (SIZE - 1) / 2, (SIZE - 1) / 2)
    frames = []
    for seed in seeds:
        scene = make_scene(seed, length_mm=required_length_mm(N_FRAMES, SPEED_MM) + 20.0)
        path = make_path(scene, N_FRAMES, SPEED_MM, seed)
        frames += list(render_sequence(scene, camera, path, seed=seed, options=options))
    return frames


@pytest.fixture(scope="module")
def plain_frames() -> list[RenderedFrame]:
    return _render([0, 1], RenderOptions())


@pytest.fixture(scope="module")
def glossy_frames() -> list[RenderedFrame]:
    return _render([4], STRONG_SPECULAR)


def _pearson(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    return float(np.corrcoef(a[mask], b[mask])[0, 1])


def _highlight_residual(lum: np.ndarray, frame: RenderedFrame) -> float:
    """How much brighter the map is on highlights than the true shading there predicts.

    The map is fitted as a * shading + b on the pixels without specular light; the residual is the
    mean of map - fit on the highlight pixels (0: highlights left no trace; the true shading
    itself is high there, which the fit accounts for).
    """
    inside = frame.valid > 0
    glossy = inside & (frame.specular > HIGHLIGHT)
    a, b = np.polyfit(frame.shading[inside & ~glossy], lum[inside & ~glossy], 1)
    return float((lum[glossy] - (a * frame.shading[glossy] + b)).mean())


def _unsuppressed_luminance(frame: RenderedFrame) -> np.ndarray:
    """The naive map: the linear value channel smoothed the same way, without specular removal."""
    inside = (frame.valid > 0).astype(np.float32)
    value = linearise(frame.rgb).max(axis=2)
    sigma = 6.0 * SIZE / 288.0
    smooth = cv2.GaussianBlur(value * inside, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(inside, (0, 0), sigma), 1e-3)
    smooth *= inside
    return np.clip(smooth / np.percentile(smooth[inside > 0], 99.5), 0.0, 1.0)


def test_classical_edges_find_the_rendered_fold_edges(plain_frames, glossy_frames):
    scores, chance = [], []
    for frame in plain_frames + glossy_frames:
        assert frame.fold_edges.sum() > 100  # the frame shows folds
        edges = classical_edges(frame.rgb, frame.valid)
        noise = np.random.default_rng(0).random(edges.shape)
        scores.append(edge_f_measure(edges, frame.fold_edges, TOLERANCE_PX, frame.valid).f_measure)
        chance.append(edge_f_measure(noise, frame.fold_edges, TOLERANCE_PX, frame.valid).f_measure)
    print("F", np.round(scores, 3), "random", np.round(chance, 3))
    assert np.mean(scores) >= F_MEAN_FLOOR
    assert np.mean(scores) >= 2.0 * np.mean(chance)
    assert all(f >= 1.4 * c for f, c in zip(scores, chance))


def test_classical_luminance_follows_the_rendered_shading(plain_frames, glossy_frames):
    for frame in plain_frames + glossy_frames:
        lum = classical_luminance(frame.rgb, frame.valid)
        assert lum.min() >= 0.0 and lum.max() <= 1.0 and not lum[frame.valid == 0].any()
        assert _pearson(lum, frame.shading, frame.valid > 0) >= R_FLOOR


def test_specular_highlights_do_not_brighten_the_luminance_map(plain_frames, glossy_frames):
    glossy = [f for f in plain_frames + glossy_frames if ((f.specular > HIGHLIGHT) & (f.valid > 0)).sum() > 200]
    assert len(glossy) >= 4  # the renderer put highlights on several frames
    for frame in glossy:
        ours = _highlight_residual(classical_luminance(frame.rgb, frame.valid), frame)
        naive = _highlight_residual(_unsuppressed_luminance(frame), frame)
        print(f"highlight residual {ours:.3f} (unsuppressed {naive:.3f})")
        assert ours <= RESIDUAL_CEILING
        assert ours <= 0.5 * naive
