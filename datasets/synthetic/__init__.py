"""Procedural colon with exact ground truth: scene, camera paths and a ray-marching renderer.

    scene = make_scene(seed)                                  # ColonScene
    path = make_path(scene, n_frames, speed_mm_per_frame, seed)  # CameraPath (poses c2w, mm)
    frame = render_frame(scene, camera, path.poses[i], seed=frame_seed(seed, i))
    for frame in render_sequence(scene, camera, path, seed=seed): ...

`camera` is any prism.core.cameras model. See render.py for the image formation and the
ground truth each RenderedFrame carries.
"""

from prism.datasets.synthetic.fields import FIELDS, field_mask
from prism.datasets.synthetic.path import CameraPath, make_path, required_length_mm
from prism.datasets.synthetic.render import (
    RenderedFrame,
    RenderOptions,
    frame_seed,
    render_frame,
    render_sequence,
)
from prism.datasets.synthetic.scene import ColonScene, make_scene
from prism.datasets.synthetic.trace import RayHits, trace_rays

__all__ = [
    "FIELDS",
    "CameraPath",
    "ColonScene",
    "RayHits",
    "RenderOptions",
    "RenderedFrame",
    "field_mask",
    "frame_seed",
    "make_path",
    "make_scene",
    "render_frame",
    "render_sequence",
    "required_length_mm",
    "trace_rays",
]
