"""SegCol (real colonoscopy frames with fold-edge labels): clips and their frames.

Layout::

    <root>/{train,valid}/Seq_<EndoMapperSeq>_<startFrame>/
      imgs/frame_0000.png                       RGB frames
      segm_maps/Seq_003_35920_segm_map_0.png    8-bit: 255 fold edge, 127/128/129 tools, 0 else
      json_files/Seq_003_35920_frame_0.json     the same folds as polylines (not read)

Label-map numbers are not zero-padded and are sorted numerically. Only the 255 pixels are fold
edges; tool pixels (127-129: the values vary with the annotation tool's antialiasing) are not
edges, they mark the instrument: the clip's valid mask leaves them out, where the overlay rules
would box a static bright instrument out with the tissue around it.
A clip without `segm_maps/` (the hidden test set) is ingested without labels. Clips sit under
a split folder (`train` / `valid`, recorded as the clip's split) or directly under the root.

SegCol publishes no calibration (its frames come from EndoMapper videos of several
endoscopes), so frames are cropped and resized without undistortion unless `--camera` is
given. Its frame rate (10-12 fps) is not stated per clip and is recorded as unknown.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from prism.datasets.source import ClipSource, SourceFrame, SourceInfo, make_clip_id, numbered_files, read_grey, read_rgb
from prism.core.errors import InputError

log = logging.getLogger(__name__)

DATASET = "segcol"
FOLD_EDGE = 255
#: Label values of instrument pixels.
TOOL_VALUES = (127, 129)
SPLIT_FOLDERS = ("train", "valid", "val", "test")

_FRAME = re.compile(r"frame_(\d+)\.png", re.I)
_LABEL = re.compile(r".*_segm_map_(\d+)\.png", re.I)


@dataclass(frozen=True)
class SegColClip(ClipSource):
    """One SegCol clip folder (with `imgs/` and, when labelled, `segm_maps/`)."""

    def _numbered(self):
        return numbered_files(self.path / "imgs", _FRAME), numbered_files(self.path / "segm_maps", _LABEL)

    def files(self) -> list[Path]:
        frames, labels = self._numbered()
        return [*frames.values(), *labels.values()]

    def validate(self) -> None:
        frames, labels = self._numbered()
        if not frames:
            raise InputError(self.path / "imgs", "no frame_NNNN.png frames")
        if (self.path / "segm_maps").is_dir():
            missing = [n for n in frames if n not in labels]
            if missing:
                raise InputError(self.path / "segm_maps", f"no label map for frame {missing[0]} "
                                                          f"({len(missing)} of {len(frames)} frames have none)")

    def info(self) -> SourceInfo:
        frames, labels = self._numbered()
        return SourceInfo(None, len(frames), {"frames": len(frames), "labelled": bool(labels)})

    def frames(self, threads: int = 0) -> Iterator[SourceFrame]:
        frames, labels = self._numbered()
        for n, path in frames.items():
            rgb = read_rgb(path)
            edge = tool = None
            if labels:
                label = read_grey(labels[n])
                if label.shape != rgb.shape[:2]:
                    raise InputError(labels[n], f"{label.shape[1]}x{label.shape[0]} label map, frame is "
                                                f"{rgb.shape[1]}x{rgb.shape[0]}")
                edge = (label == FOLD_EDGE).astype(np.uint8)
                tool = ((label >= TOOL_VALUES[0]) & (label <= TOOL_VALUES[1])).astype(np.uint8)
            yield SourceFrame(n, rgb, edge_label=edge, tool=tool if tool is not None and tool.any() else None)


def find_clips(root: Path) -> list[tuple[Path, str | None]]:
    """(clip folder, split or None) for every folder with an `imgs/` sub-folder, up to two levels down."""
    if not root.is_dir():
        raise InputError(root, "no such folder; expected SegCol's {train,valid}/Seq_*/imgs/ folders")
    found = []
    for level1 in sorted(p for p in [root, *root.iterdir()] if p.is_dir()):
        candidates = [level1] if level1 == root else [level1, *sorted(q for q in level1.iterdir() if q.is_dir())]
        for folder in candidates:
            if (folder / "imgs").is_dir():
                parent = folder.parent.name.lower()
                split = parent if folder != root and parent in SPLIT_FOLDERS else None
                found.append((folder, split))
    return sorted(set(found))


def enumerate_clips(root: str | Path, camera: Any = None) -> tuple[list[SegColClip], list[str]]:
    """The SegCol clips under `root`, and notes for the user.

    Raises:
        InputError: no such folder, or no clip in it.
    """
    root = Path(root)
    found = find_clips(root)
    if not found:
        raise InputError(root, "no SegCol clip found (folders with an imgs/ sub-folder)")
    notes = [] if camera is not None else ["no camera given: frames are cropped and resized, not undistorted"]
    names = [folder.name for folder, _ in found]
    clips = []
    for folder, split in found:
        # A name in two splits would collide as an id; the split then goes into the id.
        name = folder.name if names.count(folder.name) == 1 else f"{split}-{folder.name}"
        metadata = {"sequence": folder.name}
        if split is not None:
            metadata["split"] = split
        clips.append(SegColClip(make_clip_id(DATASET, name), DATASET, folder, camera, metadata))
    return clips, notes
