"""Undistortion to a pinhole: the remap table from any camera model to a target pinhole.

The table is built once per (source camera, target camera) pair and reused for every frame:

    map_x, map_y = build_remap(source, target)
    undistorted = cv2.remap(frame, map_x, map_y, cv2.INTER_LINEAR, borderValue=0)

For each target pixel the table holds the source pixel whose ray is the target pixel's ray.
Target pixels whose ray is outside the source's valid field get the coordinate
`INVALID_COORDINATE` (far outside any image), so cv2.remap fills them with the border value;
pixels that merely fall outside the source image get their true, out-of-range coordinate.

Which target a stored image gets is ingest's choice: by default the normalised pinhole the
PRISM authors undistorted Hyper-Kvasir to (`prism.datasets.hyperkvasir.paper_target_pinhole`,
a dataset fact, kept with the dataset), or for `--target` the pinhole `source_target_pinhole`
builds (the source's focal length on the stored crop) or `given_target_pinhole` (a camera YAML).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from prism.core.cameras.pinhole import PinholeRadTan
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

# Far outside any image, inside int16 for cv2.convertMaps' fixed-point maps.
INVALID_COORDINATE = -10000.0
# Coordinates farther out than this (pixels) are stored as INVALID_COORDINATE: they are outside
# any image all the same, and a wrong calibration (fx 1e308, k1 1e30) projects beyond float32's
# range, which the cast would turn into inf with a RuntimeWarning.
FAR_COORDINATE = 1e7

def _focal_lengths(source) -> tuple[float, float]:
    """(fx, fy) of any camera model, pixels: an omnidirectional camera's a0 is its focal length
    on the axis, stretched by c along x."""
    if hasattr(source, "fx"):
        return source.fx, source.fy
    return source.poly[0] * source.c, source.poly[0]


def source_pinhole(source, width: int, height: int) -> PinholeRadTan:
    """The source's own focal length and principal point (for an omnidirectional camera: f = a0
    and its distortion centre), rescaled from the source image size to `width` x `height`: it
    keeps the centre's magnification and crops the periphery."""
    sx, sy = width / source.width, height / source.height
    fx, fy = _focal_lengths(source)
    return PinholeRadTan(width, height, fx * sx, fy * sy, (source.cx + 0.5) * sx - 0.5,
                         (source.cy + 0.5) * sy - 0.5)


def source_target_pinhole(source, crop_side: int, size: int) -> PinholeRadTan:
    """The stored image's pinhole keeping the source camera's own magnification (`--target source`).

    The source's focal length (an omnidirectional camera's a0, stretched by c along x) is
    scaled from the `crop_side` px square crop to the `size` px stored square, and the principal
    point is the stored image's centre: the stored frame then sees about what the crop sees,
    where the paper's wide target (fx 0.64 x size, ~104 degrees across) would ask a narrower
    camera for rays outside its image (a 1280x720 video at fx 1000 keeps 21% of the frame).

    Args:
        source: the camera of the source frame (any model); only its focal length is used.
        crop_side: side of the square crop of the source frame, source pixels.
        size: side of the stored image, pixels.
    """
    s = size / crop_side
    fx, fy = _focal_lengths(source)
    centre = (size - 1) / 2.0
    return PinholeRadTan(size, size, fx * s, fy * s, centre, centre)


def given_target_pinhole(camera, size: int, where: str) -> PinholeRadTan:
    """A target pinhole given as a camera (`--target FILE.yaml`), for a `size` x `size` image.

    The camera must be a distortion-free pinhole of a square image: of the stored size, or
    of any other side (1 for a normalised K), whose K is then scaled by size / side as plain
    products (a target is a definition, as the paper's target pinhole).

    Raises:
        InputError: naming `where`: another model, distortion, or a non-square image.
    """
    if not isinstance(camera, PinholeRadTan):
        raise InputError(where, f"a target camera must be a distortion-free pinhole, got the model "
                                f"{camera.to_dict().get('model')!r}")
    if not camera.is_distortion_free:
        d = camera.to_dict()
        coefs = ", ".join(f"{k} {d[k]:g}" for k in ("k1", "k2", "p1", "p2", "k3") if d[k])
        raise InputError(where, f"a target camera must be distortion-free (the stored image is a plain "
                                f"pinhole), this one has {coefs}")
    if camera.width != camera.height:
        raise InputError(where, f"a target camera describes the square stored image: expected width == height "
                                f"(the stored size {size}, or 1 for a normalised K), got {camera.width}x{camera.height}")
    s = size / camera.width
    return PinholeRadTan(size, size, camera.fx * s, camera.fy * s, camera.cx * s, camera.cy * s)


def build_remap(source, target: PinholeRadTan) -> tuple[np.ndarray, np.ndarray]:
    """The cv2.remap table that resamples images of `source` into the pinhole `target`.

    Args:
        source: any camera model (PinholeRadTan, KannalaBrandt, Omnidirectional).
        target: a distortion-free PinholeRadTan (its width/height give the output size).

    Returns:
        (map_x, map_y): float32 arrays of shape (target.height, target.width), source pixel
        coordinates for each target pixel; INVALID_COORDINATE where the ray is outside the
        source's valid field (or lands farther than FAR_COORDINATE pixels out).

    Raises:
        InputError: the target has distortion.
    """
    if not isinstance(target, PinholeRadTan) or not target.is_distortion_free:
        raise InputError("target", f"the target of an undistortion must be a distortion-free pinhole, got {target!r}")
    u, v = np.meshgrid(np.arange(target.width, dtype=np.float64), np.arange(target.height, dtype=np.float64))
    rays = target.unproject(np.stack([u, v], axis=-1))
    # An absurd calibration overflows to inf here: marked invalid below, no RuntimeWarning.
    with np.errstate(over="ignore", invalid="ignore"):
        src = source.project(rays)
        invalid = ~np.all(np.isfinite(src) & (np.abs(src) <= FAR_COORDINATE), axis=-1)
    src[invalid] = INVALID_COORDINATE
    if np.any(invalid):
        logger.debug("remap: %d of %d target pixels are outside the source's field", int(invalid.sum()), invalid.size)
    return src[..., 0].astype(np.float32), src[..., 1].astype(np.float32)


def convert_maps_fixed_point(map_x: np.ndarray, map_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convert float32 maps to OpenCV's fixed-point pair (CV_16SC2, CV_16UC1): faster cv2.remap.

    The result interpolates at 1/32 pixel, which is the resolution cv2.remap uses internally
    for bilinear interpolation anyway.
    """
    return cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)


def remap_image(image: np.ndarray, maps, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Apply a table from `build_remap` (or `convert_maps_fixed_point`) to one image; border 0."""
    map1, map2 = maps
    return cv2.remap(image, map1, map2, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
