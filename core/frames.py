"""Frame operations of ingest: crop, undistort and resize, planned once per clip.

A `FramePlan` holds everything that is the same for every frame of a clip, computed once:
the crop, the pre-downscale and the remap tables. Per frame, only cheap OpenCV calls remain.

Geometry (OpenCV pixel convention, see `prism.core.cameras`): the source camera describes
the full source frame; it is cropped (`camera.cropped`), then scaled by the pre-downscale
(`camera.scaled`), and the remap table maps each pixel of the target pinhole (the stored
image) to that pre-scaled crop.

Why these filters:
- colour: `remap` has no area filter, so going from 1080 px straight to 288 px with a bilinear
  remap aliases. The crop is first area-downscaled to about twice the target (by a whole
  factor where one fits, `pre_scaled_side`), then remapped bilinearly with a table built for
  that scale. Without a camera (no undistortion) the crop
  is area-resized to the target directly.
- depth: never interpolated across edges (a bilinear blend of a fold and the wall behind it
  is a surface that does not exist): nearest-neighbour samples of the full-resolution crop,
  so every stored depth is a measured one, and 0 (unknown) stays 0.
- labels (thin fold edges, occlusion): max-pooled, so a one-pixel line survives any
  downscale: area-downscale then "any overlap" (> 0), dilate by the remaining scale, then
  nearest-neighbour remap.

Colour from video (`rgb_from_yuv`): a 4:2:0 frame's planes are cropped and resampled as they
are, luma and chroma to the stored size, with the same filters and geometry as above, and
only the stored image is converted to RGB (the exact BT.601 or BT.709 formula). Converting the whole
source frame first (swscale's fast integer path), then resampling three channels, cost ~0.3 ms
of CPU a frame more at 720x576, and its mean error against an exact float conversion was 1.2
grey levels, where this one's is 0.4 (chroma at full stored resolution, as the source holds it
for a 2x downscale).
"""

from __future__ import annotations

import json
import logging
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from prism.core.errors import InputError

log = logging.getLogger(__name__)

#: The colour image is area-downscaled to about this multiple of the target before the remap.
PRE_SCALE = 2.0
#: ... or by a whole factor, when that leaves at least this multiple (see `pre_scaled_side`).
MIN_WHOLE_PRE_SCALE = 1.5
#: Grey level (0-255) above which a pixel is inside the scope's field, for `--crop auto`.
FIELD_THRESHOLD = 20


@dataclass(frozen=True)
class Crop:
    """A rectangle of the source frame, pixels: columns x0..x0+w-1, rows y0..y0+h-1."""

    x0: int
    y0: int
    w: int
    h: int

    def apply(self, image: np.ndarray) -> np.ndarray:
        """The crop of an (H, W, ...) image (a view, no copy)."""
        return image[self.y0:self.y0 + self.h, self.x0:self.x0 + self.w]

    def to_list(self) -> list[int]:
        return [self.x0, self.y0, self.w, self.h]


def center_square_crop(width: int, height: int) -> Crop:
    """The centred square whose side is the shorter side of the frame (the paper's crop)."""
    side = min(width, height)
    return Crop((width - side) // 2, (height - side) // 2, side, side)


def field_crop(brightest: np.ndarray, threshold: int = FIELD_THRESHOLD) -> Crop:
    """A square around the scope's field, found in the per-pixel maximum of a few frames.

    The field is the largest bright connected region after an opening that removes thin
    burnt-in text; the square is centred on its bounding box, with side the box's longer
    side (at most the frame's shorter side), moved inside the frame.

    Args:
        brightest: (H, W) or (H, W, 3) uint8, the per-pixel maximum over the first frames.
        threshold: grey level above which a pixel is lit.

    Returns:
        The crop; the centre square when nothing is lit (a black video).
    """
    grey = brightest.max(axis=2) if brightest.ndim == 3 else brightest
    height, width = grey.shape
    lit = (grey > threshold).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    lit = cv2.morphologyEx(lit, cv2.MORPH_OPEN, kernel)
    n, _, stats, _ = cv2.connectedComponentsWithStats(lit, connectivity=8)
    if n <= 1:
        log.warning("crop auto: no lit region found; using the centre square")
        return center_square_crop(width, height)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = (int(stats[best, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                 cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    side = min(max(w, h), width, height)
    cx, cy = x + w / 2.0, y + h / 2.0
    x0 = int(round(cx - side / 2.0))
    y0 = int(round(cy - side / 2.0))
    x0 = min(max(x0, 0), width - side)
    y0 = min(max(y0, 0), height - side)
    return Crop(x0, y0, side, side)


def fit_camera(camera: Any, width: int, height: int, source: str) -> Any:
    """The camera for frames of `width` x `height`: rescaled when calibrated at another size.

    A calibration made at 1440x1080 describes 720x540 frames of the same video after scaling;
    a different aspect ratio means the calibration belongs to another video.

    Raises:
        InputError: the aspect ratios differ.
    """
    cw, ch = int(camera.width), int(camera.height)
    if (cw, ch) == (width, height):
        return camera
    sx, sy = width / cw, height / ch
    if abs(sx - sy) > 2.0 / min(cw, ch):
        raise InputError(source, f"the camera is calibrated for {cw}x{ch} images but the frames are "
                                 f"{width}x{height} (another aspect ratio): wrong calibration for this video")
    log.info("%s: camera calibrated at %dx%d, rescaled to the %dx%d frames", source, cw, ch, width, height)
    return camera.scaled(sx, sy)


def _inside(map_x: np.ndarray, map_y: np.ndarray, width: int, height: int) -> np.ndarray:
    """uint8 (H, W): 1 where the table samples inside a width x height image."""
    return ((map_x >= 0) & (map_x <= width - 1) & (map_y >= 0) & (map_y <= height - 1)).astype(np.uint8)


@dataclass(frozen=True)
class FramePlan:
    """Everything needed to turn one source frame into one stored frame.

    Build with `plan_frames`. All outputs are `size` x `size`.

    Attributes:
        crop: the crop of the source frame.
        size: side of the stored image, pixels.
        source_camera: the camera of the full source frame, or None (no undistortion).
        target: the pinhole of the stored image, or None without a source camera.
        pre_side: side of the crop after the area pre-downscale (== crop side when none).
        geometric_valid: uint8 (size, size), 1 where the stored pixel comes from inside the
            crop and the source camera's field.
    """

    crop: Crop
    size: int
    source_camera: Any
    target: Any
    pre_side: int
    geometric_valid: np.ndarray = field(repr=False)
    _rgb_maps: tuple | None = field(default=None, repr=False)
    _label_maps: tuple | None = field(default=None, repr=False)
    _depth_maps: tuple | None = field(default=None, repr=False)
    _chroma_maps: tuple | None = field(default=None, repr=False)

    @property
    def undistorts(self) -> bool:
        return self.target is not None

    def _pre(self, image: np.ndarray) -> np.ndarray:
        cropped = self.crop.apply(image)
        if self.pre_side == self.crop.w:
            return cropped
        return cv2.resize(cropped, (self.pre_side, self.pre_side), interpolation=cv2.INTER_AREA)

    def rgb(self, frame: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 source frame -> (size, size, 3) uint8 stored frame."""
        if not self.undistorts:
            return cv2.resize(self.crop.apply(frame), (self.size, self.size), interpolation=cv2.INTER_AREA)
        pre = self._pre(frame)
        return cv2.remap(pre, *self._rgb_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    @property
    def resamples_planes(self) -> bool:
        """True when `rgb_from_yuv` works on the planes (the crop's corner and side, and the
        pre-scaled side, are even, so the chroma crop is exact); otherwise it converts the
        whole frame to RGB first."""
        c = self.crop
        return not (c.x0 % 2 or c.y0 % 2 or c.w % 2 or self.pre_side % 2)

    def rgb_from_yuv(self, yuv: Any) -> np.ndarray:
        """A 4:2:0 frame (`prism.core.decode.Yuv420`) -> (size, size, 3) uint8 stored
        frame: each plane cropped and resampled to the stored size, then converted with the
        frame's own colour matrix."""
        if not self.resamples_planes:
            return self.rgb(yuv.to_rgb())
        c, n = self.crop, self.size
        y = yuv.y[c.y0:c.y0 + c.h, c.x0:c.x0 + c.w]
        chroma = [p[c.y0 // 2:(c.y0 + c.h) // 2, c.x0 // 2:(c.x0 + c.w) // 2] for p in (yuv.u, yuv.v)]
        if not self.undistorts:
            y = cv2.resize(y, (n, n), interpolation=cv2.INTER_AREA)
            chroma = [_resize_plane(p, n) for p in chroma]
        else:
            chroma_maps = self._chroma_maps
            if self.pre_side != c.w:
                # Chroma goes onto the pre-scaled luma grid (it holds about that much detail:
                # 540 chroma samples across a 1080 px crop pre-scaled to 540, used as they
                # are), where the luma table applies; at half that grid it would be blurred
                # twice over.
                y = cv2.resize(y, (self.pre_side, self.pre_side), interpolation=cv2.INTER_AREA)
                chroma = [_resize_plane(p, self.pre_side) for p in chroma]
                chroma_maps = self._label_maps
            # Outside the source: black luma, U = V = 128: RGB black, as the RGB path's border.
            y = cv2.remap(y, *self._label_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=yuv.black)
            chroma = [cv2.remap(p, *chroma_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=128) for p in chroma]
        return cv2.transform(cv2.merge([y, *chroma]), yuv.matrix)

    def depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """(H, W) float depth in mm, 0 = unknown -> (size, size) float32, nearest samples only."""
        cropped = np.ascontiguousarray(self.crop.apply(depth_mm), dtype=np.float32)
        if not self.undistorts:
            return cv2.resize(cropped, (self.size, self.size), interpolation=cv2.INTER_NEAREST)
        return cv2.remap(cropped, *self._depth_maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    def label(self, mask: np.ndarray) -> np.ndarray:
        """(H, W) mask, nonzero = on -> (size, size) uint8 0/1, max-pooled (thin lines survive)."""
        on = np.ascontiguousarray(self.crop.apply(mask) != 0, dtype=np.float32)
        if not self.undistorts:
            return (cv2.resize(on, (self.size, self.size), interpolation=cv2.INTER_AREA) > 0).astype(np.uint8)
        if self.pre_side != self.crop.w:
            on = cv2.resize(on, (self.pre_side, self.pre_side), interpolation=cv2.INTER_AREA)
        on = (on > 0).astype(np.uint8)
        # The remap samples the pre-scaled crop every pre_side/size pixels; a line thinner
        # than that is missed unless it is first widened to the sampling step.
        step = self.pre_side / self.size
        if step > 1.0:
            k = 2 * int(math.ceil(step / 2.0)) + 1
            on = cv2.dilate(on, np.ones((k, k), np.uint8))
        return cv2.remap(on, *self._label_maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    @property
    def K(self) -> np.ndarray | None:
        """3x3 intrinsics of the stored image (pixels), or None without a source camera."""
        return None if self.target is None else np.asarray(self.target.K, dtype=np.float64)


#: Plans kept for reuse: the clips of a dataset mostly share one camera, crop and size.
PLAN_CACHE_SIZE = 4
_plans: "OrderedDict[str, FramePlan]" = OrderedDict()


def _plan_key(width: int, height: int, crop: Crop, size: int, camera: Any, target: Any) -> str | None:
    """A key naming the plan exactly (the cameras' full parameters), or None when a camera
    cannot describe itself (then the plan is built every time)."""
    try:
        cams = [None if c is None else {"type": type(c).__qualname__, **c.to_dict()} for c in (camera, target)]
        return json.dumps([width, height, crop.to_list(), size, *cams], sort_keys=True)
    except (AttributeError, TypeError, ValueError):
        return None


def plan_frames(width: int, height: int, crop: Crop, size: int, camera: Any = None, target: Any = None) -> FramePlan:
    """The per-clip tables, built once for each (frame size, crop, size, cameras) and reused.

    Building the remap tables costs ~15 ms, as much as a hundred frames' resampling; the clips
    of a dataset recorded with one camera share them. A cached plan's arrays are read-only (a
    plan whose cameras cannot describe themselves is built anew each time, and not cached).

    Args:
        width, height: source frame size, pixels.
        crop: a square crop inside the frame.
        size: side of the stored image, pixels.
        camera: the camera of the full source frame (any model), or None for no undistortion.
        target: the distortion-free pinhole of the stored image (size x size); required with
            a camera.

    Raises:
        InputError: the crop is not a square inside the frame, or the target has the wrong size.
    """
    key = _plan_key(width, height, crop, size, camera, target)
    if key is not None and key in _plans:
        _plans.move_to_end(key)
        return _plans[key]
    plan = _build_plan(width, height, crop, size, camera, target)
    if key is not None:
        for value in (plan.geometric_valid, *(plan._rgb_maps or ()), *(plan._label_maps or ()),
                      *(plan._depth_maps or ()), *(plan._chroma_maps or ())):
            value.flags.writeable = False
        _plans[key] = plan
        while len(_plans) > PLAN_CACHE_SIZE:
            _plans.popitem(last=False)
    return plan


def _build_plan(width: int, height: int, crop: Crop, size: int, camera: Any, target: Any) -> FramePlan:
    from prism.core.cameras import build_remap, convert_maps_fixed_point

    if crop.w != crop.h or crop.x0 < 0 or crop.y0 < 0 or crop.x0 + crop.w > width or crop.y0 + crop.h > height:
        raise InputError("crop", f"{crop.to_list()} is not a square inside the {width}x{height} frame")
    if camera is None:
        return FramePlan(crop, size, None, None, crop.w, np.ones((size, size), np.uint8))
    if target is None or (int(target.width), int(target.height)) != (size, size):
        raise InputError("target camera", f"expected a {size}x{size} pinhole, got {target!r}")
    if (int(camera.width), int(camera.height)) != (width, height):
        raise InputError("camera", f"describes {camera.width}x{camera.height} frames, the frames are {width}x{height}")
    cam_crop = camera.cropped(crop.x0, crop.y0, crop.w, crop.h)
    pre_side = pre_scaled_side(crop.w, size)
    cam_pre = cam_crop if pre_side == crop.w else cam_crop.scaled(pre_side / crop.w, pre_side / crop.w)
    map_x, map_y = build_remap(cam_pre, target)
    depth_x, depth_y = build_remap(cam_crop, target) if pre_side != crop.w else (map_x, map_y)
    return FramePlan(
        crop=crop,
        size=size,
        source_camera=camera,
        target=target,
        pre_side=pre_side,
        geometric_valid=_inside(map_x, map_y, pre_side, pre_side),
        _rgb_maps=convert_maps_fixed_point(map_x, map_y),
        _label_maps=(map_x, map_y),
        _depth_maps=(depth_x, depth_y),
        _chroma_maps=_chroma_maps(map_x, map_y),
    )


def pre_scaled_side(crop_side: int, size: int) -> int:
    """Side of the crop after the area pre-downscale that precedes the remap (`crop_side`
    itself when it is at most PRE_SCALE x `size`: no pre-downscale).

    The bilinear remap must not step more than PRE_SCALE source pixels per stored pixel (it
    would alias), so a larger crop is area-downscaled first: by the whole factor k that brings
    it to at most PRE_SCALE x size when k divides the side and leaves at least
    MIN_WHOLE_PRE_SCALE x size (1080 -> 540 for 288 px), otherwise to PRE_SCALE x size
    exactly. A whole factor matters: OpenCV's INTER_AREA averages k x k blocks for it, ~50
    times faster than a fractional factor (1080 -> 540 takes 0.1 ms of CPU, 1080 -> 576 took
    5 ms), and a 4:2:0 frame's chroma (540 px for a 1080 px crop) then needs no resampling."""
    if crop_side <= PRE_SCALE * size:
        return crop_side
    factor = math.ceil(crop_side / (PRE_SCALE * size))
    if crop_side % factor == 0 and crop_side // factor >= MIN_WHOLE_PRE_SCALE * size:
        return crop_side // factor
    return int(round(PRE_SCALE * size))


def _resize_plane(plane: np.ndarray, side: int) -> np.ndarray:
    """A square plane resized to side x side: area-filtered down, bilinear up, as it is when
    it has that size already (a view: the callers only read it)."""
    if plane.shape[0] == side:
        return plane
    interpolation = cv2.INTER_AREA if plane.shape[0] >= side else cv2.INTER_LINEAR
    return cv2.resize(plane, (side, side), interpolation=interpolation)


def _chroma_maps(map_x: np.ndarray, map_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The luma table (pixel coordinates of the pre-scaled crop's luma) as coordinates of its
    half-resolution chroma planes, whose sample k is centred on luma pixels 2k and 2k + 1
    (coordinate 2k + 0.5). Invalid coordinates stay far outside."""
    return (map_x - 0.5) / 2, (map_y - 0.5) / 2
