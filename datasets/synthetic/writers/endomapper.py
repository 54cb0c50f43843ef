"""EndoMapper's layout, written from synthetic clips: videos, info files and calibrations.

```
OUT/Sequences/Seq_001/Seq_001.mov                       50 fps, MPEG-4 Part 2 in MOV (video.py)
OUT/Sequences/Seq_001/Seq_001_info.json                 {"endoscope_number": 3, "meta-data": []}
OUT/Calibrations/Endoscope_03/Endoscope_03_geometrical.xml   Kannala-Brandt, calibu XML
```

Info file: the real ones carry `endoscope_number` (the calibration to use) and `meta-data`
(a list naming extra data shipped with the sequence, such as COLMAP reconstructions); this
writes only those two keys, with an empty list, rather than guess at others.

Calibrations: calibu's rig XML with camera type `calibu_fu_fv_u0_v0_kb4` and
`<params> [ fu; fv; u0; v0; k1; k2; k3; k4 ] </params>`, the same model as OpenCV's
fisheye. The real files describe the 1440x1080 videos they ship with; these describe the
written video size (default 720x540, half the real one): the calibration at 1440x1080
rescaled with the pixel-centre convention, and `<width>`/`<height>` say which size it is.
The camera moves like C3VD's (`path_style.clip_style`: speed, pauses, a withdrawal, roll,
turns of about 8, 30-45 and 20 degrees for the first three clips, then 5-60).
Clips alternate between two endoscopes with the published calibrations of Endoscope_03
(ORB-SLAM3's EndoMapper settings) and Endoscope_01, so an ingest must pick the right file.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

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
)
from prism.datasets.synthetic.writers.video import write_clip_video
from prism.core.cameras import KannalaBrandt

logger = logging.getLogger(__name__)

SPEC = LayoutSpec(
    name="endomapper",
    default_size=(720, 540),
    default_speed=0.2,  # C3VD's (path_style.py): 10 mm/s at 50 fps, a slow withdrawal
    default_frames=300,  # 6 s; C3VD-like lengths (200-800 frames)
    fps=50.0,
    field="circle",
    video=True,
    summary="Sequences/Seq_NNN/Seq_NNN.mov + _info.json, Calibrations/Endoscope_XX/..._geometrical.xml, 50 fps",
)

#: Published Kannala-Brandt calibrations at 1440x1080: (fx, fy, cx, cy, k1, k2, k3, k4).
ENDOSCOPES = {
    3: (726.7941, 727.7907, 742.7416, 542.1428, -0.1289632, -0.006051189, 0.001660961, -7.847858e-05),
    1: (717.6911, 718.0214, 734.7278, 552.0724, -0.1396589, -0.0003139987, 0.001505504, -0.0001316715),
}
NATIVE_SIZE = (1440, 1080)
_CLIP_ENDOSCOPES = (3, 1)


@dataclass(frozen=True)
class EndoMapperClip:
    """One planned sequence: its render request, name and endoscope."""

    request: ClipRequest
    sequence: str
    endoscope: int

    @property
    def video_path(self) -> str:
        """Path of the video relative to the output root."""
        return f"Sequences/{self.sequence}/{self.sequence}.mov"


def endoscope_camera(number: int, size: tuple[int, int]) -> KannalaBrandt:
    """The calibration of endoscope `number`, rescaled from 1440x1080 to `size`."""
    fx, fy, cx, cy, k1, k2, k3, k4 = ENDOSCOPES[number]
    native = KannalaBrandt(*NATIVE_SIZE, fx, fy, cx, cy, k1, k2, k3, k4)
    w, h = size
    return native.scaled(w / NATIVE_SIZE[0], h / NATIVE_SIZE[1])


def camera(size: tuple[int, int]) -> KannalaBrandt:
    """The camera of the first clip (Endoscope_03) at `size`."""
    return endoscope_camera(_CLIP_ENDOSCOPES[0], size)


def plan(clips: int, frames: int, size: tuple[int, int], speed: float, seed: int) -> list[EndoMapperClip]:
    """The sequences `write` would write, with everything needed to render them again."""
    out = []
    for i in range(clips):
        endoscope = _CLIP_ENDOSCOPES[i % len(_CLIP_ENDOSCOPES)]
        name = f"Seq_{i + 1:03d}"
        request = ClipRequest(SPEC.name, i, name, clip_seed(seed, i), frames, speed,
                              endoscope_camera(endoscope, size), SPEC.field, clip_style(i, seed))
        out.append(EndoMapperClip(request, name, endoscope))
    return out


def calibration_path(number: int) -> str:
    """The calibration file of endoscope `number`, relative to the output root."""
    return f"Calibrations/Endoscope_{number:02d}/Endoscope_{number:02d}_geometrical.xml"


def targets(planned: list[EndoMapperClip]) -> list[str]:
    """Paths (relative to the output root) that `write` creates: sequence folders, calibrations."""
    return ([f"Sequences/{clip.sequence}" for clip in planned]
            + [calibration_path(n) for n in sorted({clip.endoscope for clip in planned})])


def _number(v: float) -> str:
    return repr(float(v))


def calibration_xml(cam: KannalaBrandt) -> str:
    """A calibu rig XML holding one Kannala-Brandt camera (right-down-forward axes, identity pose)."""
    params = "; ".join(_number(v) for v in (cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.k3, cam.k4))
    return (
        "<rig>\n"
        "    <camera>\n"
        '        <camera_model name="" index="0" serialno="-1" type="calibu_fu_fv_u0_v0_kb4" version="8">\n'
        f"            <width> {int(cam.width)} </width>\n"
        f"            <height> {int(cam.height)} </height>\n"
        "            <right> [ 1; 0; 0 ] </right>\n"
        "            <down> [ 0; 1; 0 ] </down>\n"
        "            <forward> [ 0; 0; 1 ] </forward>\n"
        f"            <params> [ {params} ] </params>\n"
        "        </camera_model>\n"
        "        <pose>\n"
        "            <T_wc> [ 1, 0, 0, 0; 0, 1, 0, 0; 0, 0, 1, 0 ] </T_wc>\n"
        "        </pose>\n"
        "    </camera>\n"
        "</rig>\n"
    )


def write(root: Path, planned: list[EndoMapperClip], source: FrameSource, progress: Progress | None,
          seed: int) -> tuple[list[WrittenClip], list[str]]:
    """Write the planned sequences and their endoscopes' calibrations under `root`."""
    written, calibrations = [], {}
    for clip in planned:
        path = root / clip.video_path
        path.parent.mkdir(parents=True, exist_ok=True)
        info = {"endoscope_number": clip.endoscope, "meta-data": []}
        (path.parent / f"{clip.sequence}_info.json").write_text(json.dumps(info, indent=4), encoding="utf-8")
        write_clip_video(path, clip.request, source, SPEC.fps, progress)
        calibrations[clip.endoscope] = clip.request.camera
        written.append(WrittenClip(clip.sequence, relative(path, root), clip.request.n_frames,
                                   note({"endoscope": f"{clip.endoscope:02d}"})))
    files = []
    for number, cam in sorted(calibrations.items()):
        xml = root / calibration_path(number)
        xml.parent.mkdir(parents=True, exist_ok=True)
        xml.write_text(calibration_xml(cam), encoding="utf-8")
        files.append(relative(xml, root))
    return written, files
