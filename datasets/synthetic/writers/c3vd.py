"""C3VD's layout, written from synthetic clips: one flat folder per sequence.

```
OUT/<seq>/
  0000_color.png       RGB (8-bit, 3 channels)
  0000_depth.tiff      uint16 z-depth: v = round(depth_mm / 100 * 65535); 0 = no surface
  0000_occlusion.png   uint8 0/255 (255 = occluded / invalid)
  ...
  pose.txt             one line per frame: 16 comma-separated floats, camera-to-world, mm,
                       column-major (the line is M.T.flatten(); reshape(4, 4).T gives M)
```

Sequence names are the real ones (`cecum_t1_a` ...), in an order that puts a training, a test
and a validation sequence of the paper's split among the first clips, so that a small
synthetic C3VD already exercises every split. The camera moves like C3VD's
(`path_style.clip_style`: 0.1-0.7 mm a frame, 0.2 on average like cecum_t1_a, pauses, a
withdrawal, roll); the first clip turns ~8 degrees like the real cecum_t1_a, the second
(`cecum_t4_b`, a test sequence) 30-45 (aimed at 50) through a bend of the colon, the third ~20. Without
`--frames`, each sequence has its real frame count clamped to 250-800 (cecum_t1_a 276,
cecum_t4_b 425, cecum_t4_a 465, ...). The synthetic colon has no anatomy: a name is a label
for the split, not a segment. Frames render through C3VD's omnidirectional
model (`C3VD_CAMERA`) rescaled to the written size; the default is 675x540, half the real
1350x1080, because the full size renders four times slower and nothing downstream needs it
(ingest resizes to 288). Depth beyond the format's 100 mm range is written as 65535, the
value C3VD's loader treats as invalid, like 0. The real release's normals, flow and
coverage-mesh files are not written (no part of the pipeline reads them).
C3VD's frames are consecutive video frames at 29.97 fps; the layout itself stores no rate.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TextIO

import numpy as np

from prism.datasets.c3vd import split_of  # the paper's split
from prism.datasets.c3vd_depth import encode_depth  # the format's one encoding
from prism.datasets.synthetic.path_style import clip_style
from prism.datasets.synthetic.writers.common import (
    ClipRequest,
    FrameSource,
    LayoutSpec,
    Progress,
    WrittenClip,
    clip_seed,
    note,
    relative,
    rgb_to_bgr,
    write_frames,
    write_image,
)
from prism.core.cameras import Omnidirectional
from prism.datasets.c3vd import C3VD_CAMERA
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

SPEC = LayoutSpec(
    name="c3vd",
    default_size=(675, 540),
    default_speed=0.2,  # mean step of the real cecum_t1_a (54.7 mm over 275 steps)
    default_frames=250,  # the least; `frames_of` gives each sequence its own real length
    fps=30000 / 1001,
    field="octagon",
    video=False,
    summary="<seq>/NNNN_color.png, NNNN_depth.tiff, NNNN_occlusion.png, pose.txt (29.97 fps frames)",
)


# The 22 real names; the first ones cover the paper's train, test and validation split.
SEQUENCES = (
    "cecum_t1_a", "cecum_t4_b", "cecum_t4_a", "sigmoid_t1_a", "desc_t4_a", "trans_t4_a",
    "sigmoid_t3_b", "trans_t1_a", "trans_t4_b", "sigmoid_t3_a", "cecum_t1_b", "cecum_t2_a",
    "cecum_t2_b", "cecum_t2_c", "cecum_t3_a", "sigmoid_t2_a", "trans_t1_b", "trans_t2_a",
    "trans_t2_b", "trans_t2_c", "trans_t3_a", "trans_t3_b",
)


#: Real frame counts (`../shared/reference/datasets.md`), clamped to REAL_LENGTHS when no
#: --frames is given: real-length sequences, within the 200-800 of most of the release.
FRAME_COUNTS = {
    "cecum_t1_a": 276, "cecum_t1_b": 765, "cecum_t2_a": 370, "cecum_t2_b": 1142, "cecum_t2_c": 595,
    "cecum_t3_a": 730, "cecum_t4_a": 465, "cecum_t4_b": 425, "desc_t4_a": 148, "sigmoid_t1_a": 700,
    "sigmoid_t2_a": 514, "sigmoid_t3_a": 613, "sigmoid_t3_b": 536, "trans_t1_a": 61, "trans_t1_b": 700,
    "trans_t2_a": 194, "trans_t2_b": 103, "trans_t2_c": 235, "trans_t3_a": 250, "trans_t3_b": 214,
    "trans_t4_a": 382, "trans_t4_b": 597,
}
REAL_LENGTHS = (250, 800)
#: `plan_clips` passes frames=None through: each sequence then gets `frames_of(name)`.
FRAMES_PER_SEQUENCE = True


def frames_of(sequence: str) -> int:
    """Frames of a synthetic `sequence` written without --frames: its real count, clamped to REAL_LENGTHS."""
    return int(min(max(FRAME_COUNTS[sequence], REAL_LENGTHS[0]), REAL_LENGTHS[1]))


@dataclass(frozen=True)
class C3VDClip:
    """One planned sequence: its render request and folder name."""

    request: ClipRequest
    sequence: str


def camera(size: tuple[int, int]) -> Omnidirectional:
    """C3VD's official omnidirectional camera rescaled from 1350x1080 to `size`."""
    w, h = size
    return C3VD_CAMERA.scaled(w / C3VD_CAMERA.width, h / C3VD_CAMERA.height)


def plan(clips: int, frames: int | None, size: tuple[int, int], speed: float, seed: int) -> list[C3VDClip]:
    """The sequences `write` would write, with everything needed to render them again.

    frames: per sequence; None = each sequence's real length (`frames_of`).
    """
    if clips > len(SEQUENCES):
        raise InputError("--clips", f"C3VD has {len(SEQUENCES)} sequence names; asked for {clips} clips")
    cam = camera(size)
    return [C3VDClip(ClipRequest(SPEC.name, i, name, clip_seed(seed, i), frames_of(name) if frames is None else frames,
                                 speed, cam, SPEC.field, clip_style(i, seed)), name)
            for i, name in enumerate(SEQUENCES[:clips])]


def targets(planned: list[C3VDClip]) -> list[str]:
    """Paths (relative to the output root) that `write` creates: one folder per sequence."""
    return [clip.sequence for clip in planned]


def pose_line(pose_c2w: np.ndarray) -> str:
    """One pose.txt line: the 4x4 camera-to-world matrix stored column-major, shortest exact floats."""
    values = np.asarray(pose_c2w, dtype=np.float64).T.flatten()
    return ",".join(_number(v) for v in values)


def _number(v: float) -> str:
    # repr is the shortest string that reads back to the same float; the real files write
    # 0 and 1 without a decimal point, and so does this (adding 0.0 turns -0.0 into 0.0).
    text = repr(float(v) + 0.0)
    return text[:-2] if text.endswith(".0") else text


#: The frame fields a C3VD sequence is written from.
FIELDS = ("rgb", "depth", "valid", "occlusion", "pose")


def write(root: Path, planned: list[C3VDClip], source: FrameSource, progress: Progress | None,
          seed: int) -> tuple[list[WrittenClip], list[str]]:
    """Write the planned sequences under `root`; returns the clips (no other files)."""
    written = []
    for clip in planned:
        folder = root / clip.sequence
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / "pose.txt", "w", encoding="ascii", newline="\n") as poses:
            write_frames(clip.request, source, FIELDS, partial(write_frame, folder, poses), progress)
        written.append(WrittenClip(clip.sequence, relative(folder, root), clip.request.n_frames,
                                   note({"split": split_of(clip.sequence)})))
    return written, []


def write_frame(folder: Path, poses: TextIO, i: int, frame) -> None:
    """Frame `i`'s colour, depth and occlusion images in `folder`, and its line of pose.txt."""
    stem = f"{i:04d}"
    write_image(folder / f"{stem}_color.png", rgb_to_bgr(frame.rgb))
    write_image(folder / f"{stem}_depth.tiff", encode_depth(frame.depth, frame.valid))
    write_image(folder / f"{stem}_occlusion.png", np.asarray(frame.occlusion, dtype=np.uint8))
    poses.write(pose_line(frame.pose) + "\n")
