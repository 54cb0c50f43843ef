"""C3VD (phantom colonoscopy with depth and pose ground truth): sequences and their frames.

Layout: one flat folder per sequence (`cecum_t1_a`, older copies `cecum_t1_a_under_review`)::

    NNNN_color.png       RGB
    NNNN_depth.tiff      uint16 z-depth, v -> v / 65535 * 100 mm; 0 and 65535 are invalid
    NNNN_occlusion.png   0/255, 255 where the ground truth is occluded
    pose.txt             one line per frame, 16 comma-separated floats: the camera-to-world
                         matrix in mm, stored column-major (`reshape(4, 4).T` is the matrix)

The camera is C3VD's Scaramuzza omnidirectional model: from the released calibration file
when one is found under the root (`*omnidirectional_values.txt`), else the official
constants; `--camera` overrides both. Frames are consecutive video frames at 29.97 fps.
The paper's split (test cecum_t4_b, desc_t4_a, sigmoid_t3_b, trans_t4_b; val cecum_t4_a,
sigmoid_t3_a, trans_t4_a; train the rest) is shipped here, `datasets/data/c3vd_split.txt`
(`paper_split`); every clip named after a C3VD sequence keeps it (`canonical_split`).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from prism.core.cameras.omnidir import Omnidirectional
from prism.core.errors import InputError
from prism.datasets.c3vd_depth import decode_depth
from prism.datasets.source import (ClipSource, SourceFrame, SourceInfo, make_clip_id, numbered_files, read_grey,
                                   read_rgb, shipped_lines)

log = logging.getLogger(__name__)

DATASET = "c3vd"
FPS = 30000 / 1001
LEGACY_SUFFIX = "_under_review"

_COLOR = re.compile(r"(\d+)_color\.png", re.I)
_DEPTH = re.compile(r"(\d+)_depth\.tiff?", re.I)
_OCCLUSION = re.compile(r"(\d+)_occlusion\.png", re.I)
#: Tolerance of the rigidity check of poses (the files hold ~6 significant digits).
RIGID_TOLERANCE = 1e-3
_SEQUENCE = re.compile(r"(cecum|desc|sigmoid|trans)_t[1-4]_[abc]")

# C3VD's official constants (0-based; the released calibration file is 1-based, see loaders),
# with the stretch matrix built as C3VD's renderer builds it (prism.core.cameras.omnidir's module doc).
C3VD_CAMERA = Omnidirectional(
    width=1350,
    height=1080,
    cx=678.544839263292,
    cy=542.975887548343,
    poly=(769.243600037458, 0.0, -8.12770624150226e-4, 6.25674244578925e-7, -1.19662182144280e-9),
    c=0.999986882249990,
    d=0.00288273829525059,
    e=-0.00296316513429569,
    stretch_order="column-major",
)


def sequence_name(folder_name: str) -> str:
    """The sequence's canonical name: older copies' `_under_review` suffix removed."""
    return folder_name[: -len(LEGACY_SUFFIX)] if folder_name.endswith(LEGACY_SUFFIX) else folder_name


@lru_cache(maxsize=None)
def paper_split() -> dict[str, str]:
    """C3VD sequence name (e.g. "cecum_t4_b") -> "train" | "val" | "test", as the paper used it."""
    return dict(line.split() for line in shipped_lines("c3vd_split.txt"))


def sequence_in(name: str) -> str | None:
    """The C3VD sequence named inside `name` ("c3vd_cecum_t1_a", ".../trans_t4_b_under_review"), or None."""
    match = _SEQUENCE.search(name)
    return match.group(0) if match else None


def canonical_split(name: str) -> str | None:
    """The paper's split of the sequence named inside `name` (a clip id or a source path), or None
    when it names no listed sequence (the registry asks this for every C3VD clip)."""
    sequence = sequence_in(name)
    return paper_split().get(sequence) if sequence else None


def split_of(name: str) -> str:
    """The paper's split of a sequence ("train", "val" or "test"); unlisted sequences are train."""
    return canonical_split(sequence_name(name)) or "train"


def read_poses(path: str | Path) -> np.ndarray:
    """pose.txt -> (N, 4, 4) float64 camera-to-world poses, mm.

    Each line holds the 16 entries of the matrix column-major (translation in values 13-15).

    Raises:
        InputError: unreadable file, a line without exactly 16 finite numbers, or a pose that is not
            rigid (rotation not orthonormal, last row not 0 0 0 1), naming the line.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(path, f"cannot read the pose file ({exc.strerror or exc})") from None
    poses = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = [p for p in re.split(r"[,\s]+", line.strip()) if p]
        if len(parts) != 16:
            raise InputError(path, f"line {line_no}: {len(parts)} values, expected 16 (a 4x4 matrix, column-major)")
        try:
            values = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise InputError(path, f"line {line_no}: not 16 numbers: {line.strip()!r}") from None
        if not np.isfinite(values).all():
            # float() reads "nan" and "inf", and the rigidity check below passes NaN (every
            # comparison with it is false): a NaN pose would be stored as ground truth.
            found = ", ".join(p for p, v in zip(parts, values) if not np.isfinite(v))
            raise InputError(path, f"line {line_no}: {found} in the pose; expected 16 finite numbers")
        poses.append(values.reshape(4, 4).T)
    if not poses:
        raise InputError(path, "holds no poses")
    out = np.stack(poses)
    check_rigid(out, path)
    return out


def check_rigid(poses: np.ndarray, path: str | Path) -> None:
    """Raise InputError naming the first pose that is not a rigid transform."""
    rotation = poses[:, :3, :3]
    err_orth = np.abs(np.einsum("nji,njk->nik", rotation, rotation) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rotation)
    err_row = np.abs(poses[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = np.flatnonzero((err_orth > RIGID_TOLERANCE) | (np.abs(det - 1) > RIGID_TOLERANCE) | (err_row > 1e-9))
    if bad.size:
        i = int(bad[0])
        raise InputError(path, f"line {i + 1}: not a rigid camera-to-world pose (rotation error {err_orth[i]:.2g}, "
                               f"det {det[i]:.4f}, last row {poses[i, 3].tolist()}); is the file row-major?")


@dataclass(frozen=True)
class C3VDClip(ClipSource):
    """One C3VD sequence folder.

    Attributes:
        calibration: the calibration file the camera was read from, or None (official
            constants or `--camera`); hashed with the frames, so a changed file is noticed.
    """

    calibration: Path | None = None

    def camera_file(self) -> Path | None:
        return self.calibration

    def _numbered(self):
        colors = numbered_files(self.path, _COLOR)
        depths = numbered_files(self.path, _DEPTH)
        occlusions = numbered_files(self.path, _OCCLUSION)
        return colors, depths, occlusions

    def files(self) -> list[Path]:
        colors, depths, occlusions = self._numbered()
        out = [*colors.values(), *depths.values(), *occlusions.values()]
        pose = self.path / "pose.txt"
        if pose.is_file():
            out.append(pose)
        if self.calibration is not None:
            out.append(self.calibration)
        return out

    def validate(self) -> None:
        colors, depths, occlusions = self._numbered()
        if not colors:
            raise InputError(self.path, "no NNNN_color.png frames")
        numbers = list(colors)
        if numbers != list(range(numbers[0], numbers[0] + len(numbers))):
            gap = next(n for i, n in enumerate(numbers) if n != numbers[0] + i)
            raise InputError(self.path, f"frame numbers are not consecutive (frame {numbers[0] + numbers.index(gap)} "
                                        "is missing); poses are matched to frames by position")
        missing = [n for n in numbers if n not in depths]
        if missing:
            raise InputError(self.path / f"{missing[0]:04d}_depth.tiff",
                             f"missing depth file ({len(missing)} of {len(numbers)} frames have none)")
        if occlusions:
            missing = [n for n in numbers if n not in occlusions]
            if missing:
                raise InputError(self.path / f"{missing[0]:04d}_occlusion.png",
                                 f"missing occlusion file ({len(missing)} of {len(numbers)} frames have none)")
        poses = read_poses(self.path / "pose.txt")
        if len(poses) != len(numbers):
            raise InputError(self.path / "pose.txt", f"{len(poses)} poses for {len(numbers)} frames")

    def info(self) -> SourceInfo:
        colors, _, _ = self._numbered()
        return SourceInfo(FPS, len(colors), {"frames": len(colors)})

    def frames(self, threads: int = 0) -> Iterator[SourceFrame]:
        colors, depths, occlusions = self._numbered()
        poses = read_poses(self.path / "pose.txt")
        for k, (n, color) in enumerate(colors.items()):
            rgb = read_rgb(color)
            depth_code = read_grey(depths[n])
            depth = decode_depth(depth_code, depths[n])
            occlusion = read_grey(occlusions[n]) if occlusions else None
            for name, image in (("depth", depth), ("occlusion", occlusion)):
                if image is not None and image.shape != rgb.shape[:2]:
                    raise InputError(depths[n] if name == "depth" else occlusions[n],
                                     f"{image.shape[1]}x{image.shape[0]} {name}, colour frame is "
                                     f"{rgb.shape[1]}x{rgb.shape[0]}")
            yield SourceFrame(n, rgb, depth=depth, occlusion=occlusion, pose=poses[k])


def find_calibration(root: Path) -> Path | None:
    """The released calibration file under `root` (`*omnidirectional_values.txt`), if any."""
    found = sorted(root.rglob("*omnidirectional_values.txt")) if root.is_dir() else []
    return found[0] if found else None


def find_sequences(root: Path) -> tuple[list[Path], list[str]]:
    """Folders holding `NNNN_color.png` frames: `root` itself, or its sub-folders (two levels;
    links to folders are followed, to that depth only), and a line for each entry skipped: a
    link that loops or leads nowhere, and a sub-folder with no frames and no sequence inside
    (a calibration folder, whose `*omnidirectional*` files are expected, excepted)."""
    if not root.is_dir():
        raise InputError(root, "no such folder; expected C3VD sequence folders (NNNN_color.png, pose.txt)")
    skipped: list[str] = []

    def folders_in(folder: Path) -> list[Path]:
        out = []
        for path in sorted(folder.iterdir()):
            if path.is_dir():
                out.append(path)
            elif path.is_symlink() and not path.exists():
                skipped.append(f"skipped {path}: a symbolic link that loops or leads nowhere")
        return out

    def has_frames(folder: Path) -> bool:
        return any(_COLOR.fullmatch(f.name) for f in folder.iterdir())

    inside = {p: folders_in(p) for p in folders_in(root)}
    candidates = [root, *inside, *sorted(q for children in inside.values() for q in children)]
    found = [p for p in candidates if has_frames(p)]
    for folder in candidates[1:]:
        if folder in found or any(q in found for q in inside.get(folder, ())):
            continue
        if not any("omnidirectional" in f.name for f in folder.iterdir()):
            skipped.append(f"skipped {folder}: no NNNN_color.png frames")
    return found, skipped


def enumerate_clips(root: str | Path, camera: Any = None) -> tuple[list[C3VDClip], list[str]]:
    """The C3VD sequences under `root`, and notes for the user.

    Args:
        root: a folder of sequence folders (or one sequence folder).
        camera: a camera overriding the calibration, or None.

    Raises:
        InputError: no such folder, no sequence in it, two folders of one sequence, or an
            unreadable calibration file.
    """
    from prism.core.cameras import load_c3vd_calibration

    root = Path(root)
    notes = []
    calibration = None
    if camera is None:
        calibration = find_calibration(root)
        if calibration is not None:
            camera = load_c3vd_calibration(calibration)
            notes.append(f"camera: {calibration}")
        else:
            camera = C3VD_CAMERA
            notes.append("camera: C3VD's official omnidirectional constants (no calibration file under the root)")
    folders, skipped = find_sequences(root)
    notes += skipped
    if not folders:
        raise InputError(root, "no C3VD sequence found (folders of NNNN_color.png frames)")
    clips, seen = [], {}
    for folder in folders:
        name = sequence_name(folder.name)
        if name in seen:
            raise InputError(folder, f"a second copy of sequence {name} (the first: {seen[name]})")
        seen[name] = folder
        clips.append(C3VDClip(
            clip_id=make_clip_id(DATASET, name),
            dataset=DATASET,
            path=folder,
            camera=camera,
            metadata={"split": split_of(name), "sequence": name},
            calibration=calibration,
        ))
    return clips, notes
