"""Any folder of video files, with one camera calibration for all of them (`--camera`).

Every video under the root (searched recursively; or the root itself when it is a file) is one
clip, named by its path relative to the root without the extension. The camera (a project
camera YAML, `prism.core.cameras.load_camera_yaml`) describes the full frame; it is
rescaled to videos of another size with the same aspect ratio. Without a camera the frames
are cropped and resized but not undistorted, and the stored K is nominal (say so loudly:
depth and pose training need the true one).

Framing (ingest options, `prism.pipeline.ingest.IngestOptions`): `--region left|right|x,y,w,h`
takes the part of each frame that is the image (a side-by-side RGB|depth video's half) before
the crop, and the camera then describes that region; the stored pinhole defaults to the
camera's own focal length (`--target source`), since any camera may be narrower than the
paper's wide target.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from prism.datasets.source import VideoClipSource, find_video_files, make_clip_id
from prism.core.decode import VIDEO_EXTENSIONS
from prism.core.errors import InputError

log = logging.getLogger(__name__)

DATASET = "videos"


def find_videos(root: Path) -> tuple[list[Path], list[str]]:
    """The video files under `root` (recursive), or [root] when it is a video file, and a line
    for each entry skipped (`find_video_files`)."""
    if root.is_file():
        if root.suffix.lower() not in VIDEO_EXTENSIONS:
            raise InputError(root, f"not a video file (expected one of {', '.join(VIDEO_EXTENSIONS)})")
        return [root], []
    if not root.is_dir():
        raise InputError(root, "no such file or folder")
    return find_video_files(root)


def enumerate_clips(root: str | Path, camera: Any = None) -> tuple[list[VideoClipSource], list[str]]:
    """One clip per video file under `root`, and notes for the user.

    Entries skipped (a folder named like a video, a looping link, a file of another type) are
    listed in the notes, one line each.

    Raises:
        InputError: no such folder, no video in it, or two videos that map to one clip id.
    """
    root = Path(root)
    videos, skipped = find_videos(root)
    if not videos:
        raise InputError(root, f"no video file found (extensions {', '.join(VIDEO_EXTENSIONS)})")
    notes = [] if camera is not None else [
        "no camera: frames are cropped and resized but NOT undistorted, and K is nominal (pass --camera CAMERA.yaml)"]
    notes += skipped
    clips, seen = [], {}
    for video in videos:
        name = video.stem if root.is_file() else video.relative_to(root).with_suffix("").as_posix()
        clip_id = make_clip_id(DATASET, name.replace("/", "_"))
        if clip_id in seen:
            raise InputError(video, f"maps to the same clip id {clip_id} as {seen[clip_id]}; rename one")
        seen[clip_id] = video
        clips.append(VideoClipSource(clip_id, DATASET, video, camera, {"name": name}))
    return clips, notes
