"""Classical fallback maps: they find real fold edges, follow shading, and ignore highlights."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from prism.core.errors import ShapeError
from prism.pipeline.maps.classical import classical_edges, classical_luminance, specular_mask
from prism.pipeline.maps.edge_quality import edge_f_measure

SEGCOL_CLIPS = ("Seq_003_35920", "Seq_003_59280", "Seq_015_42000")
# Measured on the three real SegCol frames at 5 px tolerance: 0.44, 0.42, 0.45 with
# classical-edges/2 (0.43, 0.34, 0.29 with /1; random maps: 0.10-0.17). The floor leaves room
# for OpenCV version differences, not for a broken detector.
REAL_F_FLOOR = 0.25


@pytest.mark.parametrize("clip", SEGCOL_CLIPS)
def test_classical_edges_find_real_segcol_fold_labels(shared_data, clip):
    folder = shared_data / "segcol" / "input" / clip
    rgb = cv2.cvtColor(cv2.imread(str(folder / "imgs" / "frame_0000.png")), cv2.COLOR_BGR2RGB)
    labels = cv2.imread(str(folder / "segm_maps" / f"{clip}_segm_map_0.png"), cv2.IMREAD_UNCHANGED) == 255
    valid = (rgb.max(axis=2) > 20).astype(np.uint8)
    edges = classical_edges(rgb, valid)
    score = edge_f_measure(edges, labels, tolerance=5.0, valid=valid)
    chance = edge_f_measure(np.random.default_rng(0).random(edges.shape), labels, tolerance=5.0, valid=valid)
    print(f"{clip}: classical F={score.f_measure:.3f} (P {score.precision:.2f}, R {score.recall:.2f}), random F={chance.f_measure:.3f}")
    assert score.f_measure >= REAL_F_FLOOR
    assert score.f_measure >= 1.5 * chance.f_measure


def test_edge_f_measure_is_one_for_the_labels_and_zero_far_away():
    labels = np.zeros((40, 40), np.uint8)
    labels[20, 5:35] = 1
    assert edge_f_measure(labels.astype(np.float32), labels).f_measure == pytest.approx(1.0)
    far = np.zeros((40, 40), np.float32)
    far[2, 5:35] = 1.0
    assert edge_f_measure(far, labels, tolerance=3.0).f_measure == 0.0
    near = np.zeros((40, 40), np.float32)
    near[22, 5:35] = 1.0  # 2 px off: inside a 3 px tolerance
    assert edge_f_measure(near, labels, tolerance=3.0).f_measure == pytest.approx(1.0)


def _shaded_disc(highlight: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A textured frame whose true shading is a smooth radial fall-off, optionally with glints."""
    h = w = 96
    yy, xx = np.mgrid[0:h, 0:w]
    shading = 1.0 / (1.0 + ((xx - 40) ** 2 + (yy - 50) ** 2) / 900.0)
    rng = np.random.default_rng(1)
    albedo = np.array([0.85, 0.45, 0.40]) * (0.85 + 0.15 * rng.random((h, w, 1)))
    image = albedo * shading[..., None]
    if highlight:
        for cy, cx in ((30, 60), (70, 25), (60, 70)):
            image[(yy - cy) ** 2 + (xx - cx) ** 2 < 9] = 1.0
    return (np.clip(image, 0, 1) * 255).astype(np.uint8), shading, np.ones((h, w), np.uint8)


def test_classical_luminance_follows_the_true_shading():
    rgb, shading, valid = _shaded_disc(highlight=False)
    lum = classical_luminance(rgb, valid)
    assert lum.min() >= 0.0 and lum.max() <= 1.0
    assert np.corrcoef(lum.ravel(), shading.ravel())[0, 1] >= 0.95


def test_highlights_do_not_dominate_the_luminance_or_edge_maps():
    rgb, shading, valid = _shaded_disc(highlight=True)
    glints = specular_mask(rgb, valid).astype(bool)
    assert glints.sum() > 50  # the three glints are found
    lum = classical_luminance(rgb, valid)
    assert np.corrcoef(lum.ravel(), shading.ravel())[0, 1] >= 0.9
    edges = classical_edges(rgb, valid)
    # Their rims are not reported as folds: around a glint the edge map is about as strong as the
    # texture elsewhere (1.5x measured), where an unsuppressed detector gives 17x.
    around = cv2.dilate(glints.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert edges[around].mean() < 2.5 * edges[~around].mean()


def test_maps_reject_frames_that_are_not_uint8_rgb():
    with pytest.raises(ShapeError, match=r"\(H, W, 3\) uint8"):
        classical_edges(np.zeros((8, 8), np.uint8))
    with pytest.raises(ShapeError):
        classical_luminance(np.zeros((8, 8, 3), np.float32))
