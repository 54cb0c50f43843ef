"""Streaming video encoding with PyAV, one RGB frame at a time, with the encoder as a parameter.

A `VideoWriter` writes (height, width, 3) uint8 RGB frames to a video file (the container, AVI,
MOV or MP4, is chosen by the file's extension) as 4:2:0 video, so memory stays flat in the clip
length. Which encoder is a list of `Encoder`s, best first: the first one this PyAV build has is
used. Two callers, two choices:

- `prism-eval predict` keeps the default, `DEFAULT_ENCODERS`: libx264 at CRF 18 (visually
  lossless, small) when the build has it, else MPEG-4 Part 2 at q 2;
- the synthetic layouts (`prism.datasets.synthetic.writers.video`) pass one fixed encoder
  (MPEG-4 Part 2 at q 1, one thread) whose output is byte-identical from run to run.

Frame size: given to the constructor, every frame must have exactly that shape (ShapeError
otherwise). Left out, it is the first frame's, with an odd side padded by one black row or
column (4:2:0 chroma needs even sides); every frame is padded the same way. The container's
frame rate is exact (a Fraction), so readers see 25 or 50 fps, not 24.99.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Mapping, Sequence

import av
import numpy as np

from prism.core.errors import PrismError, ShapeError

__all__ = ["Encoder", "DEFAULT_ENCODERS", "PIXEL_FORMAT", "VideoWriter", "has_encoder"]

logger = logging.getLogger(__name__)

PIXEL_FORMAT = "yuv420p"


@dataclass(frozen=True)
class Encoder:
    """One FFmpeg encoder and its settings.

    Args:
        codec: FFmpeg's encoder name ("libx264", "mpeg4").
        options: the encoder's own options, as FFmpeg strings ({"crf": "18"}).
        threads: encoder threads; None keeps FFmpeg's default. Several threads may split the
            picture differently from run to run: 1 keeps the output byte-identical.
    """

    codec: str
    options: Mapping[str, str] = field(default_factory=dict)
    threads: int | None = None


#: libx264 at CRF 18 when available, else MPEG-4 Part 2 at q 2 (in every PyAV wheel).
DEFAULT_ENCODERS = (Encoder("libx264", {"crf": "18"}), Encoder("mpeg4", {"qscale": "2"}))


def has_encoder(codec: str) -> bool:
    """True when this PyAV build can encode with `codec`."""
    try:
        av.codec.Codec(codec, "w")
    except Exception:  # noqa: BLE001 - PyAV raises several types for a missing encoder
        return False
    return True


class VideoWriter:
    """Write RGB frames of one size to a video file; use as a context manager or call `close`.

    Args:
        path: the file to write (its parent folder must exist); the extension picks the container.
        fps: frames per second (a Fraction is kept exactly, e.g. Fraction(30000, 1001); a float
            becomes the nearest fraction with denominator <= 1001).
        encoders: the encoders to try, best first (the first available one is used).
        size: (width, height) of every frame, pixels (even); None = the first frame's, padded
            to even sides. Given, the file is opened at once; otherwise at the first frame.

    Attributes:
        codec: the encoder used (None until the file is opened); frames: frames written.
    """

    def __init__(self, path: Path, fps: float | Fraction, *, encoders: Sequence[Encoder] = DEFAULT_ENCODERS,
                 size: tuple[int, int] | None = None):
        self.path = Path(path)
        self.rate = fps if isinstance(fps, Fraction) else Fraction(fps).limit_denominator(1001)
        self.encoders = tuple(encoders)
        self.width: int | None = None
        self.height: int | None = None
        self.codec: str | None = None
        self.frames = 0
        self._pad = size is None
        self._container = None
        self._stream = None
        if size is not None:
            self._open(int(size[0]), int(size[1]))

    def _open(self, width: int, height: int) -> None:
        try:
            self._container = av.open(str(self.path), mode="w")
        except (OSError, av.FFmpegError) as exc:
            raise PrismError(f"{self.path}: could not open for writing ({exc})") from None
        encoder = next((e for e in self.encoders if has_encoder(e.codec)), None)
        if encoder is None:
            self._container.close()
            self._container = None
            tried = ", ".join(e.codec for e in self.encoders)
            raise PrismError(f"{self.path}: no video encoder available (tried {tried})")
        self._stream = self._container.add_stream(encoder.codec, rate=self.rate, options=dict(encoder.options))
        self._stream.width = width
        self._stream.height = height
        self._stream.pix_fmt = PIXEL_FORMAT
        if encoder.threads is not None:
            self._stream.thread_count = encoder.threads
        self.width, self.height, self.codec = width, height, encoder.codec

    def write(self, rgb: np.ndarray) -> None:
        """Encode one frame: uint8 RGB of shape (height, width, 3)."""
        rgb = np.asarray(rgb)
        if self._pad and rgb.ndim == 3:
            rgb = np.pad(rgb, ((0, rgb.shape[0] % 2), (0, rgb.shape[1] % 2), (0, 0)))
        if self._stream is None and self._pad and rgb.ndim == 3:
            self._open(rgb.shape[1], rgb.shape[0])
        if rgb.shape != (self.height, self.width, 3) or rgb.dtype != np.uint8:
            expected = f"({self.height or 'H'}, {self.width or 'W'}, 3) uint8"
            raise ShapeError(f"{self.path.name} frame {self.frames}", expected, rgb.shape)
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and close the file (a writer that never opened one does nothing)."""
        if self._container is None:
            return
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()
