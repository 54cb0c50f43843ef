"""EndoMapper (real full-length colonoscopies): sequences, each with its endoscope's calibration.

Layout::

    <root>/Sequences/Seq_NNN/Seq_NNN.mov              the video (1440x1080, usually 50 fps)
    <root>/Sequences/Seq_NNN/Seq_NNN_info.json        {"endoscope_number": 3, ...}
    <root>/Calibrations/Endoscope_XX/Endoscope_XX_geometrical.xml   Kannala-Brandt (calibu kb4)

Each sequence's camera is the calibration of the endoscope its info file names, read when the
clip is ingested (a missing or broken info or calibration file fails that clip only);
`--camera` overrides it for every sequence. The frame rate is read from the container;
`--target-fps` subsamples (ingest option).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prism.datasets.source import VideoClipSource, find_video_files, make_clip_id
from prism.core.errors import InputError

log = logging.getLogger(__name__)

DATASET = "endomapper"
#: The files beside the videos that the layout holds (not listed as skipped).
INFO_SUFFIX = "_info.json"
CALIBRATION_SUFFIX = "_geometrical.xml"


@dataclass(frozen=True)
class EndoMapperClip(VideoClipSource):
    """One EndoMapper sequence video; its camera comes from its info file unless `camera` is set.

    Attributes:
        calibrations: the `Calibrations/` folder.
    """

    calibrations: Path | None = None

    @property
    def info_path(self) -> Path:
        return self.path.parent / f"{self.path.stem}{INFO_SUFFIX}"

    def calibration_path(self) -> Path:
        """The calibration file of this sequence's endoscope (from its info file).

        Raises:
            InputError: the info file is missing, not JSON, or names no endoscope.
        """
        path = self.info_path
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(path, f"cannot read the sequence's info file ({exc.strerror or exc})") from None
        except json.JSONDecodeError as exc:
            raise InputError(path, f"not valid JSON ({exc})") from None
        number = info.get("endoscope_number") if isinstance(info, dict) else None
        if isinstance(number, str) and number.strip().isdigit():
            number = int(number)
        if isinstance(number, bool) or not isinstance(number, int):
            raise InputError(path, f"field 'endoscope_number' must be an integer, got {number!r}")
        folder = self.calibrations if self.calibrations is not None else self.path.parents[2] / "Calibrations"
        return folder / f"Endoscope_{number:02d}" / f"Endoscope_{number:02d}{CALIBRATION_SUFFIX}"

    def files(self) -> list[Path]:
        if self.camera is not None:
            return [self.path]
        return [self.path, self.info_path, self.calibration_path()]

    def validate(self) -> None:
        super().validate()
        if self.camera is None:
            self._calibration()

    def _calibration(self):
        from prism.core.cameras import load_endomapper_xml

        path = self.calibration_path()
        if not path.is_file():
            raise InputError(path, f"no calibration file for the endoscope named in {self.info_path.name}")
        return load_endomapper_xml(path)

    def camera_file(self) -> Path | None:
        return None if self.camera is not None else self.calibration_path()

    def camera_for(self, width: int, height: int) -> Any:
        from prism.core.frames import fit_camera

        camera = self.camera if self.camera is not None else self._calibration()
        return fit_camera(camera, width, height, str(self.path))


def find_sequences(root: Path) -> tuple[list[Path], list[str]]:
    """Every `Seq_*` video under `<root>/Sequences/` (or under `root` when it is that folder),
    and a line for each entry skipped (`find_video_files`; info and calibration files are
    expected)."""
    if not root.is_dir():
        raise InputError(root, "no such folder; expected EndoMapper's Sequences/ and Calibrations/")
    folder = root / "Sequences" if (root / "Sequences").is_dir() else root
    return find_video_files(folder, expected=lambda path: path.name.endswith((INFO_SUFFIX, CALIBRATION_SUFFIX)))


def enumerate_clips(root: str | Path, camera: Any = None) -> tuple[list[EndoMapperClip], list[str]]:
    """The EndoMapper sequences under `root`, and notes for the user.

    Raises:
        InputError: no such folder, no video in it, or two videos of one name.
    """
    root = Path(root)
    videos, skipped = find_sequences(root)
    if not videos:
        raise InputError(root, "no EndoMapper video found (Sequences/Seq_NNN/Seq_NNN.mov)")
    calibrations = root / "Calibrations" if (root / "Calibrations").is_dir() else None
    clips, seen = [], {}
    for video in videos:
        if video.stem in seen:
            raise InputError(video, f"a second video named {video.stem} (the first: {seen[video.stem]})")
        seen[video.stem] = video
        clips.append(EndoMapperClip(make_clip_id(DATASET, video.stem), DATASET, video, camera,
                                    {"sequence": video.stem}, calibrations=calibrations))
    return clips, skipped
