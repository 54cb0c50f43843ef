"""The synthetic layouts' video files: `prism.core.video_writer` with one fixed encoder.

Codec: MPEG-4 Part 2 (FFmpeg's `mpeg4`, the codec family of DivX/Xvid AVIs), 4:2:0, with
the quantiser held at its finest step (`qmin` = `qmax` = 1; the default rate control goes
up to 31). Why this one:

- it is in every PyAV wheel and every OpenCV build that reads video, in AVI and in MOV;
- it is lossy and chroma-subsampled like the real releases, so ingest code meets real
  compression (4:2:0, block artefacts, a decoder) rather than a lossless stand-in;
- rendered frames decode back at ~37.5 dB PSNR (above the 35 dB the tests ask for; the
  4:2:0 chroma alone caps it at ~38.7 dB on renders with sensor noise). q 1-2 would halve
  the files but leave only ~36 dB; MJPEG 4:4:4 reaches 41 dB at twice the size, and is
  not what colonoscopy recorders write; FFV1 is lossless but four times larger still;
- with one encoder thread the output is byte-identical from run to run (libx264 is not).

The container's frame rate is exact (a Fraction), so readers see 25 or 50 fps, not 24.99.
`write_clip_video` is the per-clip loop both video layouts share (Hyper-Kvasir, EndoMapper).
"""

from __future__ import annotations

import logging
from fractions import Fraction
from pathlib import Path
from typing import Callable

import numpy as np

from prism.datasets.synthetic.writers.common import ClipRequest, FrameSource, Progress, write_frames
from prism.core import video_writer
from prism.core.video_writer import PIXEL_FORMAT, Encoder

__all__ = ["CODEC", "CODEC_OPTIONS", "ENCODER", "PIXEL_FORMAT", "VideoWriter", "write_clip_video"]

logger = logging.getLogger(__name__)

#: FFmpeg encoder name and private options; see the module docstring for why.
CODEC = "mpeg4"
CODEC_OPTIONS = {"qmin": "1", "qmax": "1"}
#: The one encoder of synthetic videos: one thread keeps the output byte-identical for the same input.
ENCODER = Encoder(CODEC, CODEC_OPTIONS, threads=1)


class VideoWriter(video_writer.VideoWriter):
    """Write RGB frames of one size with the synthetic layouts' fixed encoder (`ENCODER`).

    Use as a context manager; `write` takes one (height, width, 3) uint8 RGB frame at a time.

    Args:
        path: the file to write (its parent folder must exist); AVI or MOV by the extension.
        width, height: frame size, pixels (even).
        fps: frames per second (exact rational, e.g. 25 or Fraction(30000, 1001)).
    """

    def __init__(self, path: Path, width: int, height: int, fps: float | Fraction):
        super().__init__(path, fps, encoders=(ENCODER,), size=(width, height))


def write_clip_video(path: Path, request: ClipRequest, source: FrameSource, fps: float, progress: Progress | None,
                     edit: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
    """Stream a clip's frames from `source` into the video file `path`, one frame at a time.

    Args:
        path: the video to write (its parent folder must exist).
        request: the clip; its camera gives the frame size.
        source: the frame source; `progress(1)` is called after each frame.
        fps: the container's frame rate.
        edit: applied to each (H, W, 3) uint8 RGB frame before it is encoded (e.g. an overlay).
    """
    w, h = request.size
    with VideoWriter(path, w, h, fps) as video:
        write_frames(request, source, ("rgb",),
                     lambda _, frame: video.write(frame.rgb if edit is None else edit(frame.rgb)), progress)
