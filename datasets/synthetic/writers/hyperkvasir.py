"""Hyper-Kvasir's labeled-videos layout, written from synthetic clips.

```
OUT/labeled-videos/
  video-labels.csv                                   comma separated, CRLF, real header
  lower-gi-tract/quality-of-mucosal-view/BBPS-2-3/<uuid>.avi
  lower-gi-tract/quality-of-mucosal-view/BBPS-0-1/<uuid>.avi
  lower-gi-tract/anatomical-landmarks/cecum/<uuid>.avi    (a cecum video, BBPS in Finding 2)
```

Videos: 25 fps, MPEG-4 Part 2 in AVI (see `video.py`), default 720x576 (the size of most real
ones) with an octagonal field, a burnt-in text block at the top left of most clips and a
ScopeGuide inset at a lower corner of every other clip. The camera is the PRISM authors'
C3VD-derived pinhole + radial model (`hyperkvasir_default_camera`) on the centred square of
side min(W, H), so that the ingest's centre crop sees exactly that camera.

Labels: clip k takes role k mod 9 of `ROLES`, which cycles through what the real file holds:
an exact score in `Detailed description of finding`, the category only, another remark
(`irregular mucosa`) in that column, `normal mucosa` in Finding 2, a cecum video whose
Finding 2 is `BBPS 2-3`, and a video with no row at all (its BBPS is only in its folder).
The CSV also holds a few non-BBPS rows (polyps, an upper-GI ulcer) for videos this release
does not contain, as the real label file lists findings the pipeline never selects.
The folder of a non-BBPS finding follows the labeled-images naming (`anatomical-landmarks/
cecum`); the real video release's folder for it is not documented.
"""

from __future__ import annotations

import csv
import io
import logging
import uuid
from dataclasses import dataclass
from pathlib import Path

from prism.datasets.hyperkvasir import default_camera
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
)
from prism.datasets.synthetic.writers.overlays import OverlaySpec, draw_overlay, random_overlay
from prism.datasets.synthetic.writers.video import write_clip_video
from prism.core.cameras import PinholeRadTan

logger = logging.getLogger(__name__)

SPEC = LayoutSpec(
    name="hyperkvasir",
    default_size=(720, 576),
    default_speed=4.0,  # fast, hand-held colonoscopy motion (the paper's reason for intervals)
    default_frames=60,
    fps=25.0,
    field="octagon",
    video=True,
    summary="labeled-videos/<tract>/<category>/<finding>/<uuid>.avi + video-labels.csv, 25 fps",
)

HEADER = ("Video file", "Organ", "Finding 1", "Classification 1", "Detailed description of finding",
          "Finding 2", "Classification 2")
BBPS_2_3 = "lower-gi-tract/quality-of-mucosal-view/BBPS-2-3"
BBPS_0_1 = "lower-gi-tract/quality-of-mucosal-view/BBPS-0-1"
CECUM = "lower-gi-tract/anatomical-landmarks/cecum"
_QUALITY = "Quality of mucosal views"
LABELS = "labeled-videos/video-labels.csv"


@dataclass(frozen=True)
class LabelRole:
    """Where a clip's video goes and its label row (None: the video has no row in the CSV).

    `row` holds the CSV columns after `Video file`: Organ, Finding 1, Classification 1,
    Detailed description of finding, Finding 2, Classification 2.
    """

    folder: str
    row: tuple[str, str, str, str, str, str] | None

    @property
    def bbps(self) -> str:
        """The BBPS category a reader should find ("2-3" or "0-1"), from the row or the folder."""
        if self.row is not None:
            for finding in (self.row[1], self.row[4]):
                if finding.startswith("BBPS "):
                    return finding[len("BBPS "):]
        return "2-3" if self.folder == BBPS_2_3 else "0-1"

    @property
    def score(self) -> str:
        """The exact BBPS score ("0".."3") when the row gives one, else ""."""
        detail = self.row[3] if self.row is not None else ""
        return detail[len("BBPS "):] if detail.startswith("BBPS ") else ""


# The order puts the cases an ingest is most likely to get wrong within the first clips.
ROLES = (
    LabelRole(BBPS_2_3, ("Lower GI", "BBPS 2-3", _QUALITY, "BBPS 2", "", "")),
    LabelRole(BBPS_0_1, ("Lower GI", "BBPS 0-1", _QUALITY, "", "", "")),
    LabelRole(CECUM, ("Lower GI", "cecum", "Anatomical landmarks", "", "BBPS 2-3", _QUALITY)),
    LabelRole(BBPS_2_3, None),
    LabelRole(BBPS_2_3, ("Lower GI", "BBPS 2-3", _QUALITY, "", "normal mucosa", "")),
    LabelRole(BBPS_0_1, ("Lower GI", "BBPS 0-1", _QUALITY, "BBPS 1", "", "")),
    LabelRole(BBPS_2_3, ("Lower GI", "BBPS 2-3", _QUALITY, "BBPS 3", "Normal mucosa", "")),
    LabelRole(BBPS_0_1, ("Lower GI", "BBPS 0-1", _QUALITY, "irregular mucosa", "", "")),
    LabelRole(BBPS_0_1, ("Lower GI", "BBPS 0-1", _QUALITY, "BBPS 0", "", "")),
)

#: Rows of findings the release does not contain (videos not written).
OTHER_ROWS = (
    ("Lower GI", "polyps", "Pathological findings", "", "", ""),
    ("Lower GI", "dyed lifted polyps", "Therapeutic interventions", "", "", ""),
    ("Upper GI", "ulcer", "Pathological findings", "duodenum", "", ""),
)


@dataclass(frozen=True)
class HyperKvasirClip:
    """One planned clip: its render request, uuid, label role and overlay."""

    request: ClipRequest
    uuid: str
    role: LabelRole
    overlay: OverlaySpec

    @property
    def video_path(self) -> str:
        """Path of the video relative to the output root."""
        return f"labeled-videos/{self.role.folder}/{self.uuid}.avi"


def camera(size: tuple[int, int]) -> PinholeRadTan:
    """The full-frame camera: `hyperkvasir_default_camera` on the centred square of side min(W, H).

    The square starts at x0 = (W - S) // 2, y0 = (H - S) // 2 (S = min(W, H)), the centre crop
    an ingest takes; outside it the same lens model simply continues.
    """
    return default_camera(*size)  # the camera the adapter assumes: what is written is what is read


def _uuid(rng) -> str:
    return str(uuid.UUID(bytes=rng.bytes(16), version=4))


def plan(clips: int, frames: int, size: tuple[int, int], speed: float, seed: int) -> list[HyperKvasirClip]:
    """The clips `write` would write, with everything needed to render them again."""
    cam = camera(size)
    out = []
    for i in range(clips):
        rng = naming_rng(seed, SPEC.name, i)
        name = _uuid(rng)
        overlay = random_overlay(rng, text=i % 4 != 2, inset=i % 2 == 1)
        request = ClipRequest(SPEC.name, i, name, clip_seed(seed, i), frames, speed, cam, SPEC.field)
        out.append(HyperKvasirClip(request, name, ROLES[i % len(ROLES)], overlay))
    return out


def targets(planned: list[HyperKvasirClip]) -> list[str]:
    """Paths (relative to the output root) that `write` creates: the videos and the label file."""
    return [clip.video_path for clip in planned] + [LABELS]


def label_csv_text(planned: list[HyperKvasirClip], seed: int) -> str:
    """video-labels.csv as the real file writes it: CRLF line ends, none after the last row."""
    rows = [(clip.uuid, *clip.role.row) for clip in planned if clip.role.row is not None]
    for k, other in enumerate(OTHER_ROWS):
        rows.append((_uuid(naming_rng(seed, "hk-other", k)), *other))
    # Rows grouped by finding, as in the real file.
    rows.sort(key=lambda r: (r[2].casefold(), r[0]))
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(HEADER)
    writer.writerows(rows)
    return buffer.getvalue()[: -len("\r\n")]


def write(root: Path, planned: list[HyperKvasirClip], source: FrameSource, progress: Progress | None,
          seed: int) -> tuple[list[WrittenClip], list[str]]:
    """Write the planned clips and the label CSV under `root`; returns the clips and other files."""
    labels = root / LABELS
    labels.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for clip in planned:
        path = root / clip.video_path
        path.parent.mkdir(parents=True, exist_ok=True)
        overlay = draw_overlay(clip.overlay, *clip.request.size)
        write_clip_video(path, clip.request, source, SPEC.fps, progress, edit=overlay.apply)
        written.append(WrittenClip(clip.uuid, relative(path, root), clip.request.n_frames, note({
            "BBPS": clip.role.bbps, "score": clip.role.score,
            "label": "folder only" if clip.role.row is None else "",
            "overlay": "+".join(p for p in ("text" if clip.overlay.text else "",
                                            "inset" if clip.overlay.inset_corner else "") if p)})))
    # newline="" keeps the CRLFs exactly as written (no translation on any platform).
    with open(labels, "w", encoding="utf-8", newline="") as f:
        f.write(label_csv_text(planned, seed))
    return written, [relative(labels, root)]
