"""Classical edge and luminance maps: the fallbacks used when no learned weights are given.

They are named in the store (`extractor: classical-edges/2`, `classical-lum/2`) so nobody
mistakes them for EdgeNet's or LumNet's maps. Both work on one RGB frame at a time, in [0, 1]
float32 maps of the frame's size, and ignore pixels outside the clip's valid mask.

Specular light is removed in two ways. Saturated glints (bright, unsaturated pixels) carry no
information about the tissue and are inpainted (edges) or left out of the smoothing
(luminance). Unsaturated sheen is separated with the dichromatic reflection model: in linear
RGB a wet highlight adds the same amount of white to every channel, while the tissue's own
colour has a min/max channel ratio typical of the frame (rho, a low percentile over the valid
pixels), so the diffuse part of the max channel is min(max, (max - min) / (1 - rho)). Frames
are display-encoded, so they are linearised with gamma 2.2 first.

Edges: a multi-scale response on the log of that diffuse value (occluding fold contours and
the shadowed groove under a fold are brightness ratios, so the log gives the dark far lumen
the same weight as the bright near wall) combines scale-normalised gradient magnitude (steps)
with dark-ridge strength (grooves); the smoothing is a normalised convolution inside the valid
mask, so the black border makes no step, and non-maximum suppression keeps lines one pixel thin.

Luminance: the diffuse value (linear, proportional to the shading times the albedo's largest
channel, which varies least on red mucosa), smoothed inside the valid mask at a scale that
removes texture and vessels, normalised by a high percentile.
"""

from __future__ import annotations

import cv2
import numpy as np

from prism.core.errors import ShapeError

EDGE_EXTRACTOR = "classical-edges/2"
LUM_EXTRACTOR = "classical-lum/2"
#: Display encoding assumed for video frames (sRGB-like): linear = (value / 255) ** gamma.
DISPLAY_GAMMA = 2.2
#: Percentile of the min/max channel ratio taken as the tissue's own colour: low, so that
#: highlights (which raise the ratio) never set it, even when they cover much of the frame.
TISSUE_RATIO_PERCENTILE = 30.0
#: Floor added before the log (linear units; display value ~31/255): keeps sensor noise in
#: the darkest lumen from turning into edges.
LOG_FLOOR = 0.01
#: A pixel whose darkest channel is this bright (display value) is a saturated glint.
SATURATED_MIN_CHANNEL = 230


def _check_rgb(rgb: np.ndarray) -> None:
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ShapeError("rgb", "(H, W, 3) uint8", rgb.shape)


def specular_mask(rgb: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Specular highlights: bright, unsaturated pixels, slightly dilated to cover their rims.

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        valid: optional (H, W) mask, nonzero where the image is scene.

    Returns:
        (H, W) uint8 mask, 1 on highlights.
    """
    _check_rgb(rgb)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    value = hsv[..., 2].astype(np.float32)
    sat = hsv[..., 1].astype(np.float32)
    inside = value[valid > 0] if valid is not None else value
    # Relative to the frame's own brightness, so dim frames still find their highlights.
    bright = max(float(np.percentile(inside, 99.0)) * 0.92, 180.0) if inside.size else 255.0
    mask = ((value >= bright) & (sat <= 90)).astype(np.uint8)
    if valid is not None:
        mask &= (valid > 0).astype(np.uint8)
    return cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))


def suppress_specular(rgb: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """The frame with its specular highlights inpainted (Telea); (H, W, 3) uint8."""
    mask = specular_mask(rgb, valid)
    if not mask.any():
        return rgb.copy()
    return cv2.inpaint(rgb, mask, 3, cv2.INPAINT_TELEA)


_LINEAR = ((np.arange(256, dtype=np.float64) / 255.0) ** DISPLAY_GAMMA).astype(np.float32)


def linearise(rgb: np.ndarray) -> np.ndarray:
    """Display-encoded uint8 values (any shape) -> linear float32 in [0, 1] (gamma DISPLAY_GAMMA)."""
    return _LINEAR[rgb]


def diffuse_value(rgb: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """The max channel of the linear frame without its specular (white) component.

    Dichromatic model: observed channel = diffuse + s, the same s in every channel; the diffuse
    min/max ratio is the tissue's, rho (TISSUE_RATIO_PERCENTILE of the frame's ratios inside
    `valid`). Then s = max(0, (min - rho max) / (1 - rho)) and the diffuse max is max - s.
    Pixels redder than rho keep their max unchanged.

    Args:
        rgb: (H, W, 3) uint8 RGB frame, display-encoded.
        valid: optional (H, W) mask of scene pixels (where rho is measured).

    Returns:
        (H, W) float32, linear, in [0, 1].
    """
    _check_rgb(rgb)
    # The encoding is monotonic, so the channel max/min are taken on the uint8 values (a
    # reduction over the last axis of a float image is several times slower).
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    high = linearise(np.maximum(np.maximum(r, g), b))
    low = linearise(np.minimum(np.minimum(r, g), b))
    ratio = low / np.maximum(high, 1e-6)
    # Nearly black pixels have no reliable colour.
    lit = high > 0.02 if valid is None else (valid > 0) & (high > 0.02)
    rho = float(np.percentile(ratio[lit], TISSUE_RATIO_PERCENTILE)) if lit.any() else 0.0
    rho = min(rho, 0.9)  # a grey frame: keep the division well conditioned
    white = np.maximum((low - rho * high) / (1.0 - rho), 0.0)
    return np.clip(high - white, 0.0, 1.0).astype(np.float32)


def _smooth_inside(values: np.ndarray, weight: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing by normalised convolution: only pixels with weight > 0 contribute, so
    the black border (or an excluded glint) is not blurred into the scene; 0 where no support."""
    num = cv2.GaussianBlur(values * weight, (0, 0), sigma)
    den = cv2.GaussianBlur(weight, (0, 0), sigma)
    return np.where(den > 1e-3, num / np.maximum(den, 1e-3), 0.0).astype(np.float32)


def _non_max_suppression(magnitude: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Keep pixels that are maxima of `magnitude` across the direction (gx, gy); others 0."""
    angle = (np.rad2deg(np.arctan2(gy, gx)) + 180.0) % 180.0
    padded = np.pad(magnitude, 1, mode="edge")
    h, w = magnitude.shape
    centre = padded[1:-1, 1:-1]

    def shifted(dy: int, dx: int) -> np.ndarray:
        return padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]

    keep = np.zeros_like(magnitude, dtype=bool)
    bins = [
        ((angle < 22.5) | (angle >= 157.5), (0, 1)),
        ((angle >= 22.5) & (angle < 67.5), (1, 1)),
        ((angle >= 67.5) & (angle < 112.5), (1, 0)),
        ((angle >= 112.5) & (angle < 157.5), (1, -1)),
    ]
    for in_bin, (dy, dx) in bins:
        is_max = (centre >= shifted(dy, dx)) & (centre >= shifted(-dy, -dx))
        keep |= in_bin & is_max
    return np.where(keep, magnitude, 0.0).astype(np.float32)


def classical_edges(
    rgb: np.ndarray,
    valid: np.ndarray | None = None,
    scales: tuple[float, ...] = (2.0, 4.0),
    thin: bool = True,
) -> np.ndarray:
    """A fold-edge map from one frame, without learned weights.

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        valid: optional (H, W) mask, nonzero where the image is scene; edges outside it (and the
            field border itself) are zeroed.
        scales: Gaussian scales in pixels of a 288-pixel frame; they grow with the frame size.
        thin: non-maximum suppression to one-pixel-wide lines.

    Returns:
        (H, W) float32 in [0, 1]; 1 at the strongest edges of the frame.
    """
    _check_rgb(rgb)
    h, w = rgb.shape[:2]
    inside = np.ones((h, w), np.float32) if valid is None else (valid > 0).astype(np.float32)
    lum = np.log(diffuse_value(suppress_specular(rgb, valid), valid) + LOG_FLOOR)
    size_factor = min(h, w) / 288.0
    response = np.zeros((h, w), np.float32)
    best_gx = np.zeros((h, w), np.float32)
    best_gy = np.zeros((h, w), np.float32)
    for base_sigma in scales:
        sigma = base_sigma * size_factor
        smooth = _smooth_inside(lum, inside, sigma)
        gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        gxx = cv2.Sobel(smooth, cv2.CV_32F, 2, 0, ksize=3) / 4.0
        gyy = cv2.Sobel(smooth, cv2.CV_32F, 0, 2, ksize=3) / 4.0
        gxy = cv2.Sobel(smooth, cv2.CV_32F, 1, 1, ksize=3) / 4.0
        # Largest Hessian eigenvalue: positive across a dark groove (the shadow under a fold).
        lam = 0.5 * (gxx + gyy) + np.sqrt(0.25 * (gxx - gyy) ** 2 + gxy**2)
        step = sigma * np.hypot(gx, gy)  # scale-normalised gradient magnitude
        ridge = sigma**2 * np.maximum(lam, 0.0)
        combined = step + 0.5 * ridge
        better = combined > response
        response = np.where(better, combined, response)
        best_gx = np.where(better, gx, best_gx)
        best_gy = np.where(better, gy, best_gy)
    if valid is not None:
        # The smoothing makes no border step, but the Sobel stencils still straddle the border
        # and the last pixels are extrapolated: drop a margin of two smoothing scales.
        margin = max(3, int(round(2 * max(scales) * size_factor)))
        response *= cv2.erode(inside.astype(np.uint8), np.ones((2 * margin + 1, 2 * margin + 1), np.uint8))
    if thin:
        response = _non_max_suppression(response, best_gx, best_gy)
    return _normalise(response, valid)


def classical_luminance(rgb: np.ndarray, valid: np.ndarray | None = None, sigma: float = 6.0) -> np.ndarray:
    """A shading (luminance) map from one frame, without learned weights.

    Args:
        rgb: (H, W, 3) uint8 RGB frame (display-encoded).
        valid: optional (H, W) mask; the map is 0 outside it, and the smoothing does not pull the
            black border into the scene (normalised convolution).
        sigma: smoothing scale in pixels of a 288-pixel frame (removes texture and vessels).

    Returns:
        (H, W) float32 in [0, 1], linear in the light reaching the wall (1 at the 99.5th
        percentile of the frame).
    """
    _check_rgb(rgb)
    h, w = rgb.shape[:2]
    inside = np.ones((h, w), bool) if valid is None else valid > 0
    # Saturated glints say nothing about the shading under them: their neighbours fill them in.
    darkest = np.minimum(np.minimum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])
    glints = cv2.dilate((darkest >= SATURATED_MIN_CHANNEL).astype(np.uint8), np.ones((3, 3), np.uint8))
    weight = (inside & (glints == 0)).astype(np.float32)
    shading = _smooth_inside(diffuse_value(rgb, valid), weight, sigma * min(h, w) / 288.0) * inside
    return _normalise(shading, valid, low_percentile=None)


def _normalise(
    values: np.ndarray, valid: np.ndarray | None, high_percentile: float = 99.5, low_percentile: float | None = None
) -> np.ndarray:
    """Scale to [0, 1] by robust percentiles over the valid pixels (0 outside them)."""
    inside = values[valid > 0] if valid is not None else values.ravel()
    inside = inside[inside > 0] if low_percentile is None else inside
    if inside.size == 0:
        return np.zeros_like(values, dtype=np.float32)
    high = float(np.percentile(inside, high_percentile))
    low = 0.0 if low_percentile is None else float(np.percentile(inside, low_percentile))
    if high <= low:
        return np.zeros_like(values, dtype=np.float32)
    out = np.clip((values - low) / (high - low), 0.0, 1.0).astype(np.float32)
    if valid is not None:
        out[valid == 0] = 0.0
    return out
