"""SegCol's layout, written from synthetic clips: frames with fold-edge label maps and JSON.

```
OUT/{train,valid}/Seq_<EndoMapperSeq>_<startFrame>/
  imgs/frame_0000.png                          RGB, 640x480, black outside the scope's field
  segm_maps/Seq_003_35920_segm_map_0.png       8-bit grey: 255 on fold edges, 0 elsewhere
  json_files/Seq_003_35920_frame_0.json        the same folds as polylines
```

Label-map and JSON indices are not zero-padded (`_segm_map_10` sorts before `_segm_map_2`;
readers must sort numerically), exactly as in the real files. The JSON matches the real
structure: 4-space indented, no final newline,

    {"metadata": {"name": "<clip>/frame_<i>", "width": W, "height": H},
     "annotations": {"<i>": "", "colon_folds": {"<23 hex digits>": [[x, y], ...], ...}}}

with fresh fold ids in every frame (the real ids are not tracked across frames either).
Synthetic clips have no tools, so there are no tool polygons and no 127/128/129 pixels.
The fold edges are the renderer's `fold_edges`; the polylines are traced from them.
Clips go to `valid` when their index is 1 mod 4 (real split: 50 train, 14 valid), else
`train`. Camera: EndoMapper's Endoscope_03 Kannala-Brandt calibration rescaled to the frame
(SegCol's frames come from EndoMapper videos).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from prism.datasets.synthetic.writers.common import (
    ClipRequest,
    FrameSource,
    LayoutSpec,
    Progress,
    WrittenClip,
    clip_seed,
    naming_rng,
    note,
    relative,
    rgb_to_bgr,
    write_frames,
    write_image,
)
from prism.datasets.synthetic.writers.endomapper import endoscope_camera
from prism.datasets.synthetic.writers.polylines import mask_to_polylines
from prism.core.cameras import KannalaBrandt

logger = logging.getLogger(__name__)

SPEC = LayoutSpec(
    name="segcol",
    default_size=(640, 480),
    # SegCol keeps every 4th-5th frame of a 50 fps EndoMapper video (10-12 fps).
    default_speed=2.0,
    default_frames=40,
    fps=12.0,
    field="circle",
    video=False,
    summary="{train,valid}/Seq_XXX_NNNNN/{imgs,segm_maps,json_files}/ (fold edges 255)",
)

FOLD_EDGE = 255


@dataclass(frozen=True)
class SegColClip:
    """One planned clip: its render request, folder name and split."""

    request: ClipRequest
    name: str
    split: str

    @property
    def folder(self) -> str:
        """The clip folder relative to the output root."""
        return f"{self.split}/{self.name}"


def camera(size: tuple[int, int]) -> KannalaBrandt:
    """Endoscope_03's calibration (1440x1080) rescaled to `size`."""
    return endoscope_camera(3, size)


def plan(clips: int, frames: int, size: tuple[int, int], speed: float, seed: int) -> list[SegColClip]:
    """The clips `write` would write, with everything needed to render them again."""
    cam = camera(size)
    out, taken = [], set()
    for i in range(clips):
        rng = naming_rng(seed, SPEC.name, i)
        while True:
            # EndoMapper sequence number and a start frame; the real start frames are
            # five-digit multiples of 40.
            name = f"Seq_{int(rng.integers(1, 100)):03d}_{int(rng.integers(250, 2500)) * 40:05d}"
            if name not in taken:
                break
        taken.add(name)
        split = "valid" if i % 4 == 1 else "train"
        out.append(SegColClip(ClipRequest(SPEC.name, i, name, clip_seed(seed, i), frames, speed, cam, SPEC.field),
                              name, split))
    return out


def targets(planned: list[SegColClip]) -> list[str]:
    """Paths (relative to the output root) that `write` creates: one folder per clip."""
    return [clip.folder for clip in planned]


def fold_json(name: str, index: int, width: int, height: int, polylines: list[np.ndarray],
              rng: np.random.Generator) -> str:
    """The JSON text of one frame's annotation, laid out like the real files."""
    folds = {}
    for line in polylines:
        while True:
            fold_id = rng.bytes(12).hex()[:23]
            if fold_id not in folds:
                break
        folds[fold_id] = [[float(x), float(y)] for x, y in line]
    doc = {
        "metadata": {"name": f"{name}/frame_{index}", "width": int(width), "height": int(height)},
        "annotations": {str(index): "", "colon_folds": folds},
    }
    return json.dumps(doc, indent=4)


#: The frame fields a SegCol clip is written from.
FIELDS = ("rgb", "fold_edges")


def write(root: Path, planned: list[SegColClip], source: FrameSource, progress: Progress | None,
          seed: int) -> tuple[list[WrittenClip], list[str]]:
    """Write the planned clips under `root`; returns the clips (no other files)."""
    written = []
    for clip in planned:
        folder = root / clip.folder
        for sub in ("imgs", "segm_maps", "json_files"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        ids = naming_rng(seed, "segcol-ids", clip.request.index)
        write_frames(clip.request, source, FIELDS, partial(write_frame, folder, clip, ids), progress)
        written.append(WrittenClip(clip.name, relative(folder, root), clip.request.n_frames,
                                   note({"split": clip.split})))
    return written, []


def write_frame(folder: Path, clip: SegColClip, ids: np.random.Generator, i: int, frame) -> None:
    """Frame `i`'s image, fold-edge label map and JSON in the clip's `folder`; `ids` draws the fold ids."""
    w, h = clip.request.size
    edges = np.asarray(frame.fold_edges) != 0
    write_image(folder / "imgs" / f"frame_{i:04d}.png", rgb_to_bgr(frame.rgb))
    write_image(folder / "segm_maps" / f"{clip.name}_segm_map_{i}.png",
                np.where(edges, FOLD_EDGE, 0).astype(np.uint8))
    text = fold_json(clip.name, i, w, h, mask_to_polylines(edges), ids)
    (folder / "json_files" / f"{clip.name}_frame_{i}.json").write_text(text, encoding="utf-8")
