"""Video decoding with PyAV: probe a container, then decode every frame once, in order.

Why this shape:
- Every frame is decoded exactly once, sequentially (no seeking: seeking is inexact in most
  containers and re-decodes from the previous key frame).
- Decoding is threaded (`thread_type = "AUTO"`, FFmpeg's frame and slice threads), which is
  several times faster than PyAV's default; `threads` caps the decoder's threads so that
  several worker processes do not oversubscribe the cores.
- A frame's index in the source is computed from its presentation timestamp (pts), not from
  `frame.index`, which frame threading makes unreliable near the end of a stream.
- Frames in 4:2:0 YUV with BT.601 or BT.709 colours (SD and HD endoscopy video), limited or
  full range, are handed on as their planes (`Yuv420`, views of the decoder's buffers, no
  copy): ingest crops and resamples the planes and converts only the stored 288 px image to
  RGB, instead of converting the whole source frame first (measured: ~0.25 ms of CPU a frame
  less at 720x576, and less memory traffic). Any other format converts to RGB through PyAV on
  first use of `rgb`, honouring the frame's own colour space and range.
- The RGB conversion (`to_ndarray`) runs with `threads=1`: recent PyAV spawns conversion
  threads per call, which costs more than it saves on one frame and multiplies across workers.
- A container that promises more frames than it yields (a truncated AVI) is an error, so a
  half-copied file never becomes a clip that looks complete.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterator

import av
import numpy as np

from prism.core.errors import InputError

log = logging.getLogger(__name__)

#: File extensions treated as video by the folder adapters (lower case).
VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv", ".mpg", ".mpeg", ".m4v", ".wmv", ".webm", ".ts", ".mts")


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about its first video stream.

    Attributes:
        path: the file.
        width, height: frame size, pixels.
        fps: average frame rate, frames per second (from the container, not assumed).
        n_frames: frame count from the container header, or None when it does not say.
        codec: the decoder's name (e.g. "mpeg4", "h264").
        pixel_format: the decoded pixel format (e.g. "yuv420p").
    """

    path: str
    width: int
    height: int
    fps: float
    n_frames: int | None
    codec: str
    pixel_format: str | None

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fps": self.fps, "n_frames": self.n_frames,
                "codec": self.codec, "pixel_format": self.pixel_format}


#: (Kr, Kb) of the colour matrices the plane path knows, by FFmpeg colour space: BT.709 (1);
#: unspecified (2, which swscale takes as BT.601), BT.470BG (5) and SMPTE 170M (6), all BT.601.
KR_KB = {1: (0.2126, 0.0722), 2: (0.299, 0.114), 5: (0.299, 0.114), 6: (0.299, 0.114)}
#: FFmpeg colour ranges: 0 unspecified and 1 MPEG are limited (Y 16-235); 2 JPEG is full.
FULL_RANGE = 2
_matrices: dict[tuple[int, bool], np.ndarray] = {}


def yuv_to_rgb_matrix(colorspace: int, full_range: bool) -> np.ndarray:
    """float32 (3, 4): RGB = M @ (Y, U, V, 1) for a colour space of `KR_KB` (ITU-R BT.601 /
    BT.709: R = Y + 2(1 - Kr) Cr, B = Y + 2(1 - Kb) Cb, G from Y = Kr R + Kg G + Kb B), with Y,
    Cb, Cr first scaled from the limited range (16-235, 16-240) unless `full_range`."""
    key = (colorspace, bool(full_range))
    if key not in _matrices:
        kr, kb = KR_KB[colorspace]
        kg = 1.0 - kr - kb
        ys, cs = (1.0, 1.0) if full_range else (255 / 219, 255 / 224)
        m = np.array([[ys, 0.0, 2 * (1 - kr) * cs],
                      [ys, -2 * kb * (1 - kb) / kg * cs, -2 * kr * (1 - kr) / kg * cs],
                      [ys, 2 * (1 - kb) * cs, 0.0]])
        offset = np.array([0.0 if full_range else 16.0, 128.0, 128.0])
        _matrices[key] = np.hstack([m, -(m @ offset)[:, None]]).astype(np.float32)
    return _matrices[key]


class Yuv420:
    """The three planes of a decoded 4:2:0 frame (views of the decoder's buffers, which this
    object keeps alive; never written to), with what it takes to turn them into RGB.

    Attributes:
        y: uint8 (H, W) luma.
        u, v: uint8 (H/2, W/2) chroma (Cb, Cr), each sample centred on a 2x2 block of luma.
        matrix: float32 (3, 4), RGB = matrix @ (Y, U, V, 1) (`yuv_to_rgb_matrix`).
        black: the luma of black (16 in the limited range, 0 in the full range).
    """

    __slots__ = ("y", "u", "v", "matrix", "black", "_frame")

    def __init__(self, frame, full_range: bool) -> None:
        self._frame = frame
        self.y, self.u, self.v = (np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, :p.width]
                                  for p in frame.planes)
        self.matrix = yuv_to_rgb_matrix(frame.colorspace, full_range)
        self.black = 0 if full_range else 16

    @classmethod
    def of(cls, frame) -> "Yuv420 | None":
        """The planes of a PyAV frame, or None when it is not 4:2:0 of an even size in a colour
        space of `KR_KB` (then convert it through PyAV instead)."""
        name = frame.format.name
        if name not in ("yuv420p", "yuvj420p") or frame.width % 2 or frame.height % 2:
            return None
        if frame.colorspace not in KR_KB:
            return None
        return cls(frame, full_range=name == "yuvj420p" or frame.color_range == FULL_RANGE)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(H, W, 3): the shape of the frame as RGB."""
        return (*self.y.shape, 3)

    def to_rgb(self) -> np.ndarray:
        """uint8 (H, W, 3) RGB of the whole frame (PyAV's conversion)."""
        return self._frame.to_ndarray(format="rgb24", threads=1)


class DecodedFrame:
    """One decoded frame.

    Attributes:
        index: the frame's index in the source (0-based), from its timestamp.
        yuv: the frame's planes when it is 4:2:0 in a known colour space (`Yuv420.of`), else None.
        rgb: uint8 (H, W, 3) RGB, converted on first use.
    """

    __slots__ = ("index", "yuv", "_frame", "_rgb")

    def __init__(self, index: int, frame) -> None:
        self.index = index
        self._frame = frame
        self._rgb: np.ndarray | None = None
        self.yuv = Yuv420.of(frame)

    @property
    def rgb(self) -> np.ndarray:
        if self._rgb is None:
            self._rgb = self._frame.to_ndarray(format="rgb24", threads=1)
        return self._rgb


def _open(path: Path):
    if not path.is_file():
        raise InputError(path, "no such video file")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot open as a video ({exc.__class__.__name__}: {exc})") from None
    if not container.streams.video:
        container.close()
        raise InputError(path, "has no video stream")
    demuxer = container.format.name
    if demuxer == "image2" or demuxer.endswith("_pipe"):
        # FFmpeg opens a still image as a one-frame "video" (png_pipe, jpeg_pipe, ...): a
        # picture renamed .avi would be stored as a clip of one frame.
        description = container.format.long_name
        container.close()
        raise InputError(path, f"is an image ({description}), not a video; expected a video file")
    return container


def _rate(stream) -> Fraction | None:
    for rate in (stream.average_rate, stream.guessed_rate, stream.base_rate):
        if rate is not None and rate > 0:
            return Fraction(rate)
    return None


def probe_video(path: str | Path) -> VideoInfo:
    """Read a video's size, frame rate, header frame count and codec without decoding it.

    Raises:
        InputError: the file is missing, not a video, or states no frame rate.
    """
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        rate = _rate(stream)
        if rate is None:
            raise InputError(path, "the video stream states no frame rate")
        ctx = stream.codec_context
        return VideoInfo(
            path=str(path),
            width=int(ctx.width),
            height=int(ctx.height),
            fps=float(rate),
            n_frames=int(stream.frames) if stream.frames else None,
            codec=str(ctx.name),
            pixel_format=str(ctx.pix_fmt) if ctx.pix_fmt else None,
        )
    finally:
        container.close()


def decode_frames(path: str | Path, *, threads: int = 0) -> Iterator[DecodedFrame]:
    """Decode every frame of a video once, in presentation order.

    Args:
        path: the video file.
        threads: decoder threads (0: FFmpeg chooses, about one per core).

    Yields:
        DecodedFrame: index strictly increasing; its planes (`yuv`) or RGB.

    Raises:
        InputError: the file cannot be opened or decoded, or ends before the frame count its
            header states (truncated).
    """
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        stream.codec_context.thread_count = max(0, int(threads))
        rate = _rate(stream)
        time_base = stream.time_base
        header_frames = int(stream.frames) if stream.frames else 0
        first_pts = None
        last_index = -1
        warned = False
        decoded = 0
        try:
            for frame in container.decode(stream):
                index = last_index + 1
                if frame.pts is not None and rate is not None and time_base is not None:
                    if first_pts is None:
                        first_pts = frame.pts
                    from_pts = int(round(float((frame.pts - first_pts) * time_base * rate)))
                    if from_pts > last_index:
                        index = from_pts
                    elif not warned:
                        log.warning("%s: timestamps do not increase at frame %d; numbering frames in decode order",
                                    path, decoded)
                        warned = True
                last_index = index
                decoded += 1
                yield DecodedFrame(index, frame)
        except av.FFmpegError as exc:
            raise InputError(path, f"cannot decode frame {decoded} ({exc.__class__.__name__}: {exc})") from None
        if decoded == 0:
            raise InputError(path, "holds no decodable frame")
        # Headers are occasionally off by one or two frames (edit lists, a dropped last
        # B-frame); a larger shortfall means the file is cut short.
        if header_frames and decoded < header_frames - max(2, math.ceil(0.001 * header_frames)):
            raise InputError(path, f"truncated: the header says {header_frames} frames, "
                                   f"only {decoded} could be decoded")
    finally:
        container.close()
