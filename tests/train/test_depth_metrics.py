"""prism.train.depth_metrics: depth metrics against the formulas written from method.md."""

from __future__ import annotations

import numpy as np
import pytest

from prism.core.errors import InputError, ShapeError
from prism.datasets.c3vd_depth import decode_depth
from prism.train import depth_metrics as m


def assert_rel(actual, expected, rel=1e-6):
    assert actual == pytest.approx(expected, rel=rel, abs=1e-12)


# --- depth: reference implementation written from the formulas in method.md --------------------


def reference_depth(gt, pred, max_depth, min_depth=1e-3, scaling="median", mask=None):
    keep = np.zeros(gt.shape, bool)
    for idx in np.ndindex(gt.shape):
        g = gt[idx]
        keep[idx] = (
            np.isfinite(g) and g > 0 and min_depth <= g <= max_depth and (mask is None or mask[idx])
        )
    g = gt[keep]
    p = pred[keep]
    if scaling == "median":
        p = p * (np.median(g) / np.median(p))
    elif scaling != "none":
        p = p * scaling
    p = np.minimum(np.maximum(p, min_depth), max_depth)
    err = g - p
    delta = np.maximum(g / p, p / g)
    return {
        "abs_rel": np.mean(np.abs(err) / g),
        "sq_rel": np.mean(err**2 / g),
        "rmse": np.sqrt(np.mean(err**2)),
        "rmse_log": np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
        "mae": np.mean(np.abs(err)),
        "medae": np.median(np.abs(err)),
        "a1": np.mean(delta < 1.25),
        "a2": np.mean(delta < 1.25**2),
        "a3": np.mean(delta < 1.25**3),
    }


def random_depth_pair(rng, shape=(24, 32)):
    gt = rng.uniform(2.0, 115.0, size=shape)  # some above the 100 mm cap
    gt[rng.random(shape) < 0.1] = 0.0
    gt[rng.random(shape) < 0.03] = np.nan
    pred = gt * 0.05 * np.exp(rng.normal(scale=0.2, size=shape))
    pred[np.isnan(pred) | (pred == 0)] = 1.0
    pred.flat[:5] = 50.0  # far too large after scaling: exercises the cap
    return gt, pred


@pytest.mark.parametrize("scaling", ["median", "none", 17.0])
def test_depth_metrics_match_the_formulas_on_random_maps_with_invalid_pixels(scaling):
    rng = np.random.default_rng(0)
    gt, pred = random_depth_pair(rng)
    mask = rng.random(gt.shape) > 0.2
    options = m.DepthOptions(max_depth=100.0, scaling=scaling)
    result = m.depth_frame_metrics(gt, pred, options, mask)
    expected = reference_depth(gt, pred, 100.0, scaling=scaling, mask=mask)
    for key in m.DEPTH_METRICS:
        assert result.metrics[key] == pytest.approx(expected[key], rel=1e-9, abs=1e-12), key
    valid = np.isfinite(gt) & (gt > 0) & (gt <= 100.0) & mask
    assert result.n_valid == int(valid.sum())


def test_depth_metrics_average_frames_with_equal_weight_and_per_clip():
    rng = np.random.default_rng(1)
    pairs = [random_depth_pair(rng) for _ in range(4)]
    options = m.DepthOptions(max_depth=100.0)
    frames = []
    for i, (g, p) in enumerate(pairs):
        frames += m.depth_metrics(g, p, options, clip="a" if i < 3 else "b", frames=[i])
    empty = m.depth_frame_metrics(np.zeros((4, 4)), np.ones((4, 4)), options, clip="b", frame=9)
    result = m.aggregate_depth(frames + [empty], options)
    per_frame = [reference_depth(g, p, 100.0) for g, p in pairs]
    for key in m.DEPTH_METRICS:
        assert result["overall"][key] == pytest.approx(
            np.mean([f[key] for f in per_frame]), rel=1e-9
        )
        assert result["per_clip"]["a"][key] == pytest.approx(
            np.mean([f[key] for f in per_frame[:3]]), rel=1e-9
        )
        assert result["per_clip"]["b"][key] == pytest.approx(per_frame[3][key], rel=1e-9)
    assert result["overall"]["n_frames"] == 4
    assert result["overall"]["n_frames_without_valid_pixels"] == 1
    assert result["options"] == {"scaling": "median", "min_depth": 1e-3, "max_depth": 100.0}


def test_depth_metrics_of_a_batch_equal_per_frame_calls_and_accept_tensors():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    g = np.stack([random_depth_pair(rng)[0] for _ in range(3)])
    p = np.abs(g) + 1.0
    p[np.isnan(p)] = 1.0
    options = m.DepthOptions(max_depth=100.0)
    batch = m.depth_metrics(
        torch.from_numpy(g[:, None]).float(), torch.from_numpy(p[:, None]).float(), options
    )
    for i, frame in enumerate(batch):
        single = m.depth_frame_metrics(g[i].astype(np.float32), p[i].astype(np.float32), options)
        assert frame.frame == i
        assert frame.metrics == pytest.approx(single.metrics, rel=1e-12)


def test_median_scaling_makes_a_scaled_predictor_exact():
    rng = np.random.default_rng(3)
    gt = rng.uniform(5, 90, size=(16, 16))
    result = m.depth_frame_metrics(gt, gt * 0.0123, m.DepthOptions(max_depth=100.0))
    assert result.scale == pytest.approx(1 / 0.0123, rel=1e-12)
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "mae", "medae"):
        assert result.metrics[key] == pytest.approx(0.0, abs=1e-12)
    assert result.metrics["a1"] == 1.0


def test_predictions_are_capped_to_the_range_and_gt_outside_it_ignored():
    gt = np.array([[10.0, 150.0], [0.0, 50.0]])
    pred = np.array([[500.0, 1.0], [1.0, 50.0]])
    result = m.depth_frame_metrics(gt, pred, m.DepthOptions(max_depth=100.0, scaling="none"))
    assert result.n_valid == 2  # 150 mm and 0 are not valid ground truth
    assert result.metrics["mae"] == pytest.approx((90.0 + 0.0) / 2)


def test_c3vd_depth_decoded_in_float64_is_millimetres_with_0_and_65535_invalid():
    raw = np.array([[0, 1, 32768], [65534, 65535, 6553]], dtype=np.uint16)
    depth = decode_depth(raw, dtype=np.float64)  # what prism-eval reads C3VD ground truth with
    assert depth.dtype == np.float64
    np.testing.assert_allclose(depth[0, 1:], [100 / 65535, 32768 * 100 / 65535], rtol=1e-15)
    assert depth[1, 0] == pytest.approx(65534 * 100 / 65535, rel=1e-15)
    assert depth[0, 0] == 0.0 and depth[1, 1] == 0.0
    result = m.depth_frame_metrics(depth, np.ones((2, 3)), m.DepthOptions(max_depth=100.0))
    assert result.n_valid == 4


def test_depth_inputs_are_validated():
    options = m.DepthOptions(max_depth=100.0)
    with pytest.raises(ShapeError):
        m.depth_frame_metrics(np.ones((4, 4)), np.ones((4, 5)), options)
    with pytest.raises(InputError, match="non-finite"):
        m.depth_frame_metrics(np.ones((2, 2)), np.full((2, 2), np.nan), options)
    with pytest.raises(InputError, match="median"):
        m.depth_frame_metrics(np.ones((2, 2)), np.zeros((2, 2)), options)
    with pytest.raises(InputError):
        m.DepthOptions(max_depth=100.0, scaling="mean")
    with pytest.raises(InputError):
        m.DepthOptions(max_depth=1e-4)
    with pytest.raises(InputError, match="no valid pixel"):
        m.aggregate_depth(
            [m.depth_frame_metrics(np.zeros((2, 2)), np.ones((2, 2)), options)], options
        )
