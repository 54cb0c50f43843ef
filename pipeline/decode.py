"""Video decoding with PyAV: probe a container, then decode every frame once, in order.

Why this shape:
- Every frame is decoded exactly once, sequentially (no seeking: seeking is inexact in most
  containers and re-decodes from the previous key frame).
- Decoding is threaded (`thread_type = "AUTO"`, FFmpeg's frame and slice threads), which is
  several times faster than PyAV's default; `threads` caps the decoder's threads so that
  several worker processes do not oversubscribe the cores.
- A frame's index in the source is computed from its presentation timestamp (pts), not from
  `frame.index`, which frame threading makes unreliable near the end of a stream.
- Frames in 4:2:0 YUV with BT.601 colours (what SD endoscopy video is) are handed on as their
  planes (`Yuv420`, views of the decoder's buffers, no copy): ingest crops and resamples the
  planes and converts only the stored 288 px image to RGB, instead of converting the whole
  source frame first (measured: ~0.25 ms of CPU a frame less at 720x576, and less memory
  traffic). Any other format converts to RGB through PyAV on first use of `rgb`, honouring
  the frame's own colour space and range.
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

from prism.pipeline.errors import InputError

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


#: FFmpeg colour spaces whose matrix is BT.601's (unspecified, as swscale assumes; BT.470BG;
#: SMPTE 170M) and colour ranges that are the limited "MPEG" range (unspecified; MPEG).
BT601_COLORSPACES = (2, 5, 6)
LIMITED_RANGES = (0, 1)


class Yuv420:
    """The three planes of a decoded 4:2:0 frame in BT.601 limited-range YUV (views of the
    decoder's buffers, which this object keeps alive; never written to).

    Attributes:
        y: uint8 (H, W) luma.
        u, v: uint8 (H/2, W/2) chroma (Cb, Cr), each sample centred on a 2x2 block of luma.
    """

    __slots__ = ("y", "u", "v", "_frame")

    def __init__(self, frame) -> None:
        self._frame = frame
        self.y, self.u, self.v = (np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, :p.width]
                                  for p in frame.planes)

    @classmethod
    def of(cls, frame) -> "Yuv420 | None":
        """The planes of a PyAV frame, or None when it is not 4:2:0 BT.601 limited range with
        an even size (then convert it through PyAV instead)."""
        if frame.format.name != "yuv420p" or frame.width % 2 or frame.height % 2:
            return None
        if frame.colorspace not in BT601_COLORSPACES or frame.color_range not in LIMITED_RANGES:
            return None
        return cls(frame)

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
        yuv: the frame's planes when it is 4:2:0 BT.601 (`Yuv420.of`), else None.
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
