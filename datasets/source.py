"""What every dataset adapter produces: clip sources, each able to yield its frames.

An adapter (`prism.datasets.hyperkvasir`, `.c3vd`, `.segcol`, `.endomapper`, `.videos`)
enumerates the clips of a raw dataset as `ClipSource` objects: small, frozen and picklable,
so that ingest can hand one to a worker process. The heavy work (reading, decoding) happens
only in `ClipSource.frames`, one frame at a time.

Subclasses say where the frames come from: `VideoClipSource` decodes a video file with
PyAV; image-sequence datasets (C3VD, SegCol) override `frames`, `files` and `validate`.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import cv2
import numpy as np

from prism.core.decode import VIDEO_EXTENSIONS, Yuv420, decode_frames, probe_video
from prism.core.errors import InputError

log = logging.getLogger(__name__)

_CLIP_ID_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def shipped_lines(name: str) -> list[str]:
    """The non-empty, non-comment lines of `datasets/data/<name>`, a fact shipped with prism.datasets
    (the paper's splits: `c3vd_split.txt`, `hyperkvasir_paper_videos.txt`, `hyperkvasir_paper_order.txt`).

    Raises:
        InputError: the file is not installed (a broken installation).
    """
    try:
        text = resources.files("prism.datasets").joinpath("data", name).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"prism.datasets data/{name}", f"not installed with prism.datasets ({exc})") from None
    return [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def make_clip_id(dataset: str, name: str) -> str:
    """`<dataset>-<name>`, with characters a folder name should not hold replaced by `_`."""
    safe = _CLIP_ID_UNSAFE.sub("_", name).strip("._") or "clip"
    return f"{dataset}-{safe}"


@dataclass(frozen=True)
class SourceFrame:
    """One frame of a source, before any processing.

    Attributes:
        index: the frame's index in the source (0-based).
        rgb: uint8 (H, W, 3) RGB; None when the frame comes as `yuv` (use `rgb_image()`).
        depth: float32 (H, W) z-depth in mm, 0 = unknown; None when the dataset has none.
        occlusion: (H, W), nonzero where the ground truth is occluded; or None.
        edge_label: (H, W), nonzero on annotated fold edges; or None.
        tool: (H, W), nonzero on annotated instruments (SegCol's labels); or None. Not stored:
            the clip's valid mask leaves out every pixel a tool covers in some frame.
        pose: float64 (4, 4) camera-to-world, mm; or None.
        yuv: a video frame's 4:2:0 planes (`prism.core.decode.Yuv420`), which ingest
            resamples before converting to RGB; or None.
    """

    index: int
    rgb: np.ndarray | None
    depth: np.ndarray | None = None
    occlusion: np.ndarray | None = None
    edge_label: np.ndarray | None = None
    pose: np.ndarray | None = None
    yuv: Yuv420 | None = None
    tool: np.ndarray | None = None

    def __post_init__(self):
        if self.rgb is None and self.yuv is None:
            raise ValueError("a SourceFrame needs rgb or yuv")

    @property
    def shape(self) -> tuple[int, int, int]:
        """(H, W, 3): the colour image's shape."""
        return tuple(self.rgb.shape) if self.rgb is not None else self.yuv.shape

    def rgb_image(self) -> np.ndarray:
        """uint8 (H, W, 3) RGB of the whole frame (converted from `yuv` when that is what it holds)."""
        return self.rgb if self.rgb is not None else self.yuv.to_rgb()


@dataclass(frozen=True)
class SourceInfo:
    """What is known about a source before decoding it.

    Attributes:
        fps: frames per second of the source, or None when the dataset does not say.
        n_frames: number of frames, or None when unknown before decoding.
        details: JSON-able facts worth recording (codec, size, ...).
    """

    fps: float | None
    n_frames: int | None
    details: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ClipSource:
    """One clip of a raw dataset.

    Attributes:
        clip_id: the clip's id in the store (`<dataset>-<name>`).
        dataset: the adapter's name ("hyperkvasir", "c3vd", ...).
        path: the video file, or the folder of an image sequence.
        camera: the camera of the full source frame, or None (no undistortion, unless the
            subclass knows a default, see `camera_for`).
        metadata: JSON-able facts recorded in the clip's attributes (bbps, split, ...).

    The ground-truth arrays a clip gets (depth, occlusion, pose, edge_label) are those its
    frames carry (`SourceFrame` fields that are not None in its first frame).
    """

    clip_id: str
    dataset: str
    path: Path
    camera: Any = None
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def files(self) -> list[Path]:
        """Every file whose content defines the clip (hashed for provenance and resumption)."""
        return [self.path]

    def validate(self) -> None:
        """Check the source before anything is written; raises InputError naming the file."""

    def info(self) -> SourceInfo:
        """Frame rate and count, as far as known without decoding."""
        return SourceInfo(None, None)

    def frames(self, threads: int = 0) -> Iterator[SourceFrame]:
        """The frames, in order, one at a time."""
        raise NotImplementedError

    def camera_file(self) -> Path | None:
        """The calibration file `camera_for` reads, to name in errors; None when the camera
        comes from no file of the dataset (given, or a default)."""
        return None

    def camera_for(self, width: int, height: int) -> Any:
        """The camera of the full source frame of this size (the calibration, rescaled if needed)."""
        from prism.core.frames import fit_camera

        if self.camera is None:
            return None
        return fit_camera(self.camera, width, height, str(self.path))


@dataclass(frozen=True)
class VideoClipSource(ClipSource):
    """A clip that is one video file, decoded with PyAV."""

    def validate(self) -> None:
        probe_video(self.path)

    def info(self) -> SourceInfo:
        video = probe_video(self.path)
        return SourceInfo(video.fps, video.n_frames, video.to_dict())

    def frames(self, threads: int = 0) -> Iterator[SourceFrame]:
        for frame in decode_frames(self.path, threads=threads):
            if frame.yuv is not None:
                yield SourceFrame(frame.index, None, yuv=frame.yuv)
            else:
                yield SourceFrame(frame.index, frame.rgb)


def read_rgb(path: Path) -> np.ndarray:
    """An 8-bit colour image file as uint8 (H, W, 3) RGB; InputError when unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(path, "cannot be read as an image (missing, truncated or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_grey(path: Path) -> np.ndarray:
    """A single-channel image file as stored (uint8 or uint16, (H, W)); InputError when unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "cannot be read as an image (missing, truncated or not an image)")
    if image.ndim == 3:
        # Some tools save a grey map as three equal channels.
        image = image[..., 0]
    return image


def find_video_files(folder: Path, expected: Callable[[Path], bool] = lambda path: False
                     ) -> tuple[list[Path], list[str]]:
    """The video files under `folder` (recursive, sorted), and one line per entry skipped, with
    the reason, for the user: a folder named like a video, a symbolic link that loops or leads
    nowhere, a symbolic link to a folder (not followed, so a loop cannot recurse), and a file
    that is not a video (its suffix is none of VIDEO_EXTENSIONS) unless `expected(path)` says
    the layout holds it (a label file, an info file) or it is hidden (`.DS_Store`).

    Every entry is looked at once (`rglob` does not descend into linked folders), so a link
    to a folder above it is listed, not followed forever.
    """
    videos: list[Path] = []
    skipped: list[str] = []
    for path in sorted(folder.rglob("*")):
        is_video = path.suffix.lower() in VIDEO_EXTENSIONS
        if path.is_symlink():
            try:
                target = path.resolve(strict=True)
            except FileNotFoundError:
                skipped.append(f"skipped {path}: a symbolic link to nothing ({os.readlink(path)})")
                continue
            except (OSError, RuntimeError):  # ELOOP; Python 3.11 raises RuntimeError for it
                skipped.append(f"skipped {path}: a symbolic link that loops")
                continue
            if target.is_dir():
                skipped.append(f"skipped {path}: a symbolic link to a folder (not followed)")
                continue
        if path.is_dir():
            if is_video:
                skipped.append(f"skipped {path}: a folder, not a video file")
        elif not path.is_file():
            skipped.append(f"skipped {path}: not a regular file")
        elif is_video:
            videos.append(path)
        elif not expected(path) and not path.name.startswith("."):
            skipped.append(f"skipped {path}: not a video file (expected one of {', '.join(VIDEO_EXTENSIONS)})")
    return videos, skipped


def numbered_files(folder: Path, pattern: re.Pattern[str]) -> dict[int, Path]:
    """Files of `folder` whose name matches `pattern` (group 1 = the frame number), by number.

    Numbers are compared as integers, so `_10` sorts after `_2` (SegCol does not zero-pad).

    Raises:
        InputError: two files carry the same number.
    """
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for path in folder.iterdir():
        m = pattern.fullmatch(path.name)
        if not m:
            continue
        n = int(m.group(1))
        if n in out:
            raise InputError(folder, f"{out[n].name} and {path.name} are both frame {n}")
        out[n] = path
    return dict(sorted(out.items()))
