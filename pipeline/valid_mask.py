"""The valid mask of a clip: inside the scope's field, outside burnt-in overlays.

Losses ignore the pixels this mask zeroes, so it must remove what is not scene: the black
border around the scope's (round or octagonal) field, and what the video processor burns into
every frame (status text, the green ScopeGuide position box, icons). None of these has a fixed
place across videos, so they are found in each clip's own frames, in one streaming pass:

- `ValidMaskAccumulator.add` keeps the per-pixel running minimum and maximum of the stored
  frames (two uint8 images: memory does not grow with the clip);
- `finish` turns them into the mask:
  * field: pixels lit at some point of the clip (max > threshold), largest connected region,
    filled to its convex hull (the field is convex; the dark lumen must not make holes);
  * overlay: pixels that never change (max - min small) and look like an overlay, green-
    dominant (the ScopeGuide box) or bright and colourless (text, icons). Mucosa is red-
    dominant, and a moving scene is never static, so neither rule removes scene, with one
    exception the second rule must allow for: a clipped-white specular highlight that stays
    put while the scope moves slowly is static, bright and colourless too. Text is strokes a
    few pixels wide; a highlight is a broad blob, so bright colourless regions that hold a
    disc of 4% of the image (with the pieces beside them) are kept as scene. Large
    overlay regions are filled to their bounding box (the box's drawing changes as the scope
    moves, its background does not), and every overlay is widened by a pixel for the
    compression and resampling halo around it.
  * Overlays are only looked for when the clip moves: with too few distinct frames, or most
    of the field static, "never changes" means nothing and only the field is used.
- tools: where a dataset labels its instruments (SegCol), a labelled pixel is never an overlay
  candidate (a static bright instrument is bright, colourless and still, and its overlay box
  took the tissue around it), and pixels labelled tool in at least TOOL_MIN_SHARE of the frames
  are left out of the mask: the instrument itself, not its box. (The mask is one per clip: a
  tool crossing the view is left in where it passes.)
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import cv2
import numpy as np

log = logging.getLogger(__name__)

#: A pixel labelled tool in at least this share of a clip's frames is left out of its mask.
TOOL_MIN_SHARE = 0.5


@dataclass(frozen=True)
class MaskRules:
    """Thresholds of the valid-mask rules (grey levels 0-255 of the stored frames).

    Attributes:
        field_threshold: a pixel lit above this at least once is inside the field.
        static_range: max - min over the clip at or below this: the pixel never changes
            (lossy compression leaves a few levels of noise on static pixels).
        green_margin: green-dominant: G above both R and B - 40, and above R by this.
        text_max_saturation: colourless: max - min channel at or below this.
        text_min_value: bright: max channel at or above this.
        min_frames: fewer distinct frames: overlays are not looked for.
        max_static_fraction: more of the field static: overlays are not looked for.
        box_min_fraction: overlay regions larger than this fraction of the image are filled
            to their bounding box when they fill at least `box_min_fill` of it.
        box_min_fill: see box_min_fraction.
        text_max_thickness: text-like regions that hold a disc this wide (a fraction of the
            image's shorter side) are not text: burnt-in text is strokes a few pixels wide,
            whereas a saturated highlight that stays put while the scope moves slowly is a
            broad blob of the same colourless white.
    """

    field_threshold: int = 20
    static_range: int = 16
    green_margin: int = 25
    text_max_saturation: int = 48
    text_min_value: int = 140
    min_frames: int = 8
    max_static_fraction: float = 0.5
    box_min_fraction: float = 0.002
    box_min_fill: float = 0.4
    text_max_thickness: float = 0.04


def _channel_max(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (H, W) uint8, the largest of the three channels (NumPy's max over a
    last axis of 3 is ~1 ms at 288 px; this is a few tens of microseconds)."""
    a, b, c = cv2.split(image)
    return cv2.max(cv2.max(a, b), c)


class ValidMaskAccumulator:
    """Streams the per-pixel min and max of a clip's stored frames, then builds its valid mask.

    Args:
        height, width: size of the stored frames, pixels.
        rules: the thresholds (defaults suit 8-bit endoscopy video).
    """

    def __init__(self, height: int, width: int, rules: MaskRules | None = None):
        self.rules = rules or MaskRules()
        self._lo = np.full((height, width, 3), 255, np.uint8)
        self._hi = np.zeros((height, width, 3), np.uint8)
        self.frames = 0
        self._tool_count: np.ndarray | None = None  # frames in which each pixel is a labelled tool

    def add(self, rgb: np.ndarray, tool: np.ndarray | None = None) -> None:
        """Add one stored frame, (H, W, 3) uint8 (skip frozen repeats: they carry no motion),
        and its tool label, (H, W) uint8 0/1 at the same size, where the dataset has one."""
        cv2.min(self._lo, rgb, dst=self._lo)
        cv2.max(self._hi, rgb, dst=self._hi)
        if tool is not None:
            if self._tool_count is None:
                self._tool_count = np.zeros(tool.shape, np.uint32)
            self._tool_count += tool != 0
        self.frames += 1

    def finish(self, geometric_valid: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """The valid mask and what was found.

        Args:
            geometric_valid: (H, W) uint8, 1 where the stored pixel comes from inside the
                source image and camera field (from the frame plan); None: everywhere.

        Returns:
            (valid, info): valid uint8 (H, W) 0/1; info a JSON-able dict (recorded as the
            clip's `valid_mask` attribute), fractions of the whole stored frame (H * W pixels):
            - field_fraction: inside the field as found: lit, inside `geometric_valid`, one
              pixel in from its edge, and the hull of the scene *without* the overlays, so an
              overlay on the view's edge is cut out of the field with a sliver beside it (the
              hull's chord). A view lying wholly inside the scope's field thus reports less
              than 1 when text or the ScopeGuide box sits in its corner (a Hyper-Kvasir clip's
              field_fraction 0.947 with a valid share of 0.900: 4.7% of the frame is overlay
              inside the field, and the 5.3% outside it is overlay on the edge cut away with
              its sliver, not scene the scope does not see);
            - overlay_fraction: overlay pixels inside that field; the valid share is
              field_fraction - overlay_fraction (- tool_fraction);
            - tool_fraction, tool_min_share (only where tools were labelled): the labelled
              instrument inside the field, left out of the mask, and the share of frames a
              pixel must be tool in for that;
            - static_fraction: share of the field that never changes; overlays: "detected"
              or why they were not looked for; frames: distinct frames seen; rules: the
              thresholds (`MaskRules`).
        """
        r = self.rules
        h, w = self._hi.shape[:2]
        geom = np.ones((h, w), np.uint8) if geometric_valid is None else (geometric_valid != 0).astype(np.uint8)
        if self.frames == 0:
            return np.zeros((h, w), np.uint8), {"frames": 0, "field_fraction": 0.0, "overlay_fraction": 0.0,
                                                "overlays": "no frames"}
        lit = _channel_max(self._hi) > r.field_threshold
        static = _channel_max(cv2.absdiff(self._hi, self._lo)) <= r.static_range
        tools = None
        if self._tool_count is not None:
            static &= self._tool_count == 0  # a labelled instrument is never an overlay
            tools = self._tool_count >= TOOL_MIN_SHARE * self.frames
        field = self._field(lit) & geom
        field_px = max(int(field.sum()), 1)
        static_fraction = float((static & (field != 0)).sum()) / field_px
        overlay = np.zeros((h, w), np.uint8)
        if self.frames < r.min_frames:
            status = f"skipped: {self.frames} distinct frames (< {r.min_frames})"
        elif static_fraction > r.max_static_fraction:
            status = f"skipped: {static_fraction:.0%} of the field never changes (camera not moving)"
        else:
            # floor((hi + lo) / 2) in uint8, without the overflow of hi + lo.
            middle = (self._hi >> 1) + (self._lo >> 1) + (self._hi & self._lo & 1)
            overlay = self._overlay(static, middle)
            # An inset straddling the field's edge is lit too: the field is the hull of the
            # scene without it, or the hull would take in the black border beside the inset.
            field = self._field(lit & (overlay == 0)) & geom
            status = "detected"
        # One pixel in from the field's edge and the geometric border: those pixels blend the
        # scene with the black outside (compression, bilinear resampling).
        field = cv2.erode(field, np.ones((3, 3), np.uint8))
        valid = (field != 0) & (overlay == 0)
        if tools is not None:
            valid &= ~tools
        info = {
            "frames": self.frames,
            "field_fraction": round(float(field.mean()), 6),
            "overlay_fraction": round(float(((overlay != 0) & (field != 0)).mean()), 6),
            "static_fraction": round(static_fraction, 6),
            "overlays": status,
            # The thresholds the mask was made with: part of the clip's recipe (a change of a
            # default shows in the store fingerprint, not only in the code).
            "rules": asdict(r),
        }
        if tools is not None:  # only with tool labels: other clips' records stay as they were
            info["tool_fraction"] = round(float((tools & (field != 0)).mean()), 6)
            info["tool_min_share"] = TOOL_MIN_SHARE
        return valid.astype(np.uint8), info

    @staticmethod
    def _field(lit: np.ndarray) -> np.ndarray:
        lit = lit.astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(lit, connectivity=8)
        if n <= 1:
            return np.zeros_like(lit)
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        # The hull of a region is the hull of its outer boundary's pixels (an inner pixel is
        # never a hull vertex): the same polygon as from every pixel, from a few hundred points.
        contours, _ = cv2.findContours((labels == best).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        hull = cv2.convexHull(np.concatenate(contours))
        field = np.zeros_like(lit)
        cv2.fillConvexPoly(field, hull, 1)
        return field

    def _thin(self, candidates: np.ndarray, region: np.ndarray) -> np.ndarray:
        """`candidates` (H, W bool, static and text-like) less those beside a part of `region`
        (H, W bool, text-like whether static or not) that holds a disc of `text_max_thickness`
        of the image: blobs, not strokes.

        The breadth is measured on `region`, not on the candidates: a highlight (or a pale fold
        under the light) is static only in parts while the scope moves slowly, in strips whose
        width depends on the motion and on where the pixel grid samples them (on a real C3VD
        frame at 80-288 px the static strips held a disc at some sizes only, so 3-9% of the
        frame was boxed out as text at the others), whereas the bright colourless region they
        belong to is broad at every size. Text is strokes in both."""
        h, w = candidates.shape
        side = max(3, 2 * int(round(self.rules.text_max_thickness * min(h, w) / 2)) + 1)
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (side, side))
        mask = candidates.astype(np.uint8)
        cores = cv2.morphologyEx((region | candidates).astype(np.uint8), cv2.MORPH_OPEN, disc)
        if not cores.any():
            return candidates
        # Regions are taken within a disc's reach of each other, so letters of a line of text
        # group together (and hold no core), and a blob's pieces group with its core.
        _, labels = cv2.connectedComponents(cv2.dilate(mask, disc), connectivity=8)
        broad = np.unique(labels[cores != 0])
        return candidates & ~np.isin(labels, broad[broad != 0])

    def _overlay(self, static: np.ndarray, colour: np.ndarray) -> np.ndarray:
        r = self.rules
        red, green, blue = (c.astype(np.int16) for c in cv2.split(colour))
        greenish = (green >= red + r.green_margin) & (green >= blue - 40)
        value = np.maximum(np.maximum(red, green), blue)
        saturation = value - np.minimum(np.minimum(red, green), blue)
        textish = (saturation <= r.text_max_saturation) & (value >= r.text_min_value)
        text = self._thin(static & textish, textish)
        overlay = ((static & greenish) | text).astype(np.uint8)
        overlay = cv2.dilate(overlay, np.ones((3, 3), np.uint8))
        h, w = overlay.shape
        n, _, stats, _ = cv2.connectedComponentsWithStats(overlay, connectivity=8)
        for k in range(1, n):
            x, y, bw, bh, area = (int(stats[k, j]) for j in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                              cv2.CC_STAT_HEIGHT, cv2.CC_STAT_AREA))
            if area >= r.box_min_fraction * h * w and area >= r.box_min_fill * bw * bh:
                overlay[y:y + bh, x:x + bw] = 1
        return cv2.dilate(overlay, np.ones((3, 3), np.uint8))
