"""Render frames of the procedural colon through any camera model, with exact ground truth.

Image formation (linear RGB, then display encoding):

    shading  = clip(cos(theta) * (light_mm / t)^2, 0, 1)       point light at the camera centre
    specular = clip(k_s * wetness * cos(theta)^n * (light_mm / t)^2, 0, 1)   wet highlight
    linear   = albedo * light_rgb * shading + specular
    rgb      = 255 * clip(linear * vignetting * exposure, 0, 1)^(1 / gamma) + sensor noise

where t is the distance from the camera centre to the wall point and theta the angle
between the wall normal and the direction back to the camera (the light and the viewer are
at the same place, so Blinn-Phong's half vector is the view direction). Vignetting falls
off as 1 - v (r / r_half_diagonal)^2. Sensor noise is Gaussian with variance
read^2 + shot^2 * value (in 8-bit units), drawn from `np.random.default_rng(seed)`; a
sequence seeds frame i with `frame_seed(seed, i)` so any frame can be rendered alone.

Ground truth: z-depth along the optical axis (mm, 0 where there is no wall within
`max_depth_mm` or outside the field), the pose, the valid mask, the occlusion mask (pixels
whose wall point is hidden from the next camera centre by the colon wall, C3VD's
convention of 255 = occluded; all 0 without a next pose), fold edges (`edges.py`), the
diffuse shading, albedo, specular term and normals.

The same scene and pose can be rendered through any other camera (call `render_frame` again
with it; `RenderOptions.clean()` turns off noise and vignetting so that two renders differ
only by their projection).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Iterator

import numpy as np

from prism.datasets.synthetic.edges import fold_edge_map
from prism.datasets.synthetic.fields import field_mask
from prism.datasets.synthetic.path import CameraPath
from prism.datasets.synthetic.scene import ColonScene
from prism.datasets.synthetic.trace import trace_rays
from prism.core.errors import InputError

logger = logging.getLogger(__name__)

_BUNDLE_TILES = (16, 4)  # pixels per side of the ray bundles marched as cones, coarse to fine


@dataclass(frozen=True)
class RenderOptions:
    """How a frame is lit and exposed (all fields have working defaults).

    Args:
        light_mm: distance at which a wall facing the camera gets shading 1, mm.
        light_rgb: colour of the light (linear RGB).
        exposure: multiplies the linear image before encoding.
        specular: k_s, strength of the wet highlight.
        shininess: n, the highlight's exponent (larger: smaller, sharper highlights).
        vignetting: v, fraction of brightness lost at the image's corners.
        gamma: display encoding exponent.
        noise: add sensor noise.
        read_noise, shot_noise: noise parameters, 8-bit units.
        max_depth_mm: farthest wall that counts as seen (z-depth), mm.
        occlusion: compute the occlusion mask when a next pose is given (one more ray cast,
            about a third of the render time); False leaves it all 0.
    """

    light_mm: float = 16.0
    light_rgb: tuple[float, float, float] = (1.0, 0.95, 0.9)
    exposure: float = 1.0
    specular: float = 0.6
    shininess: float = 40.0
    vignetting: float = 0.35
    gamma: float = 2.2
    noise: bool = True
    read_noise: float = 1.2
    shot_noise: float = 0.35
    max_depth_mm: float = 120.0
    occlusion: bool = True

    @classmethod
    def clean(cls, **changes) -> "RenderOptions":
        """No sensor noise and no vignetting: renders of one pose through two cameras then
        agree wherever they see the same wall point."""
        return replace(cls(noise=False, vignetting=0.0), **changes)


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One rendered frame and its ground truth (H, W = the camera's image size).

    rgb: uint8 (H, W, 3) RGB, black outside the field.
    depth: float32 (H, W) z-depth along the optical axis, mm; 0 = no wall within
        max_depth_mm, or outside the field.
    pose: float64 (4, 4) camera-to-world, mm.
    valid: uint8 (H, W) 1 inside the field where a wall point was found (depth > 0).
    occlusion: uint8 (H, W) 0/255; 255 where the wall point seen here is hidden from the
        next frame's camera centre by the colon wall (C3VD: 255 = occluded); 0 where not
        valid, and everywhere when the frame was rendered without a next pose.
    fold_edges: uint8 (H, W) 1 on visible fold crests and fold occluding contours (~1 px).
    shading: float32 (H, W) in [0, 1], cos(theta) * (light_mm / t)^2 clipped; no albedo,
        no specular; 0 where not valid.
    albedo: float32 (H, W, 3) in [0, 1], linear RGB; 0 where not valid.
    specular: float32 (H, W) in [0, 1], the specular term added to the linear image.
    normals: float32 (H, W, 3) unit wall normals in the camera frame, pointing into the
        lumen (toward the camera); 0 where not valid.
    field: uint8 (H, W) 1 inside the scope's field of view and the camera model's domain.
    """

    rgb: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    valid: np.ndarray
    occlusion: np.ndarray
    fold_edges: np.ndarray
    shading: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    normals: np.ndarray
    field: np.ndarray


def frame_seed(seed: int, index: int) -> int:
    """Seed of frame `index` of a sequence rendered with `seed` (stable across runs)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint64)[0])


def _check_pose(pose) -> np.ndarray:
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.all(np.isfinite(p)):
        raise InputError("pose_c2w", f"expected a finite 4x4 camera-to-world matrix, got shape {p.shape}")
    r = p[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0 or \
            np.abs(p[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError("pose_c2w", "expected a rigid transform (orthonormal rotation, det +1, "
                                     "last row 0 0 0 1)")
    return p


def _camera_rays(camera, in_mask: np.ndarray):
    """Unit rays of every pixel (H, W, 3) in the camera frame; NaN where unusable, and the mask."""
    h, w = in_mask.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.full((h, w, 3), np.nan)
    sel = in_mask.astype(bool)
    rays[sel] = camera.unproject(np.stack([u[sel], v[sel]], axis=-1))
    ok = sel & np.all(np.isfinite(rays), axis=-1) & (rays[..., 2] > 1e-6)
    rays[~ok] = np.nan
    return rays, ok


def render_frame(scene: ColonScene, camera, pose_c2w, *, seed: int, field: str = "circle",
                 options: RenderOptions = RenderOptions(), next_pose=None) -> RenderedFrame:
    """Render the wall seen by `camera` at `pose_c2w`, with its ground truth.

    Args:
        scene: the colon.
        camera: any prism.core.cameras model (rays from camera.unproject).
        pose_c2w: (4, 4) camera-to-world, mm; the camera centre must be inside the lumen.
        seed: seed of the sensor noise (the only random part of a render).
        field: the scope's field of view, "circle", "octagon" or "none" (see fields.py).
        options: lighting and exposure.
        next_pose: (4, 4) pose of the next frame, for the occlusion mask (optional).

    Returns:
        RenderedFrame (deterministic: the same arguments give byte-identical arrays).
    """
    pose = _check_pose(pose_c2w)
    nxt = None if next_pose is None else _check_pose(next_pose)
    width, height = int(camera.width), int(camera.height)
    mask = field_mask(width, height, field)
    rays, ok = _camera_rays(camera, mask)
    rot, origin = pose[:3, :3], pose[:3, 3]

    pix = np.nonzero(ok.ravel())[0]
    d_cam = rays.reshape(-1, 3)[pix]
    d_world = d_cam @ rot.T
    t_max = options.max_depth_mm / d_cam[:, 2]
    uu, vv = pix % width, pix // width
    bundles = [(vv // b) * (width // b + 1) + uu // b for b in _BUNDLE_TILES]
    hits = trace_rays(scene, origin, d_world, t_max, bundles=bundles)
    logger.debug("render %dx%d: %d rays, %d hits, %.1f steps/ray", width, height, pix.size,
                 int(hits.hit.sum()), float(hits.steps.mean()) if pix.size else 0.0)

    n_pix = width * height
    hit_pix = pix[hits.hit]
    dh = d_world[hits.hit]
    t = hits.t[hits.hit]
    s = hits.s[hits.hit]
    phi = hits.phi[hits.hit]

    # Normals and lighting at the hit points.
    pts = origin + t[:, None] * dh
    px, py, pz = (np.ascontiguousarray(pts[:, k]) for k in range(3))
    s = scene._newton_s(px, py, pz, s, 2)
    geo = scene._frame_coords(px, py, pz, s)
    grad = scene._surface_gradient(s, geo)
    normal = grad / np.linalg.norm(grad, axis=-1, keepdims=True)
    shading, albedo, specular, linear = _light(scene, s, phi, normal, dh, t, options)

    # Full-image ground truth.
    depth = np.zeros(n_pix, dtype=np.float32)
    depth[hit_pix] = t * d_cam[hits.hit, 2]
    valid = np.zeros(n_pix, dtype=np.uint8)
    valid[hit_pix] = 1
    shade_img = np.zeros(n_pix, dtype=np.float32)
    shade_img[hit_pix] = shading
    spec_img = np.zeros(n_pix, dtype=np.float32)
    spec_img[hit_pix] = specular
    alb_img = np.zeros((n_pix, 3), dtype=np.float32)
    alb_img[hit_pix] = albedo
    nrm_img = np.zeros((n_pix, 3), dtype=np.float32)
    nrm_img[hit_pix] = normal @ rot  # world -> camera: R^T n
    lin_img = np.zeros((n_pix, 3))
    lin_img[hit_pix] = linear

    # Fold edges need per-pixel fold coordinates and ray lengths.
    t_img = np.zeros(n_pix)
    t_img[hit_pix] = t
    fid = np.zeros(n_pix, dtype=np.int64)
    fx = np.zeros(n_pix)
    fh = np.zeros(n_pix)
    fl = np.zeros(n_pix)
    fid[hit_pix], fx[hit_pix], fh[hit_pix], fl[hit_pix] = scene._fold_info(
        s, geo["cos"], geo["sin"], geo["i"])
    shape = (height, width)
    edges = fold_edge_map(t_img.reshape(shape), valid.reshape(shape).astype(bool), ok, rays,
                          fid.reshape(shape), fx.reshape(shape), fh.reshape(shape), fl.reshape(shape))

    occlusion = np.zeros(n_pix, dtype=np.uint8)
    if nxt is not None and options.occlusion and hit_pix.size:
        hidden = _hidden_from(scene, nxt[:3, 3], pts, [b[hits.hit] for b in bundles])
        occlusion[hit_pix[hidden]] = 255

    rgb = _encode(lin_img.reshape(height, width, 3), ok, options, seed)
    return RenderedFrame(
        rgb=rgb, depth=depth.reshape(shape), pose=pose.copy(), valid=valid.reshape(shape),
        occlusion=occlusion.reshape(shape), fold_edges=edges, shading=shade_img.reshape(shape),
        albedo=alb_img.reshape(height, width, 3), specular=spec_img.reshape(shape),
        normals=nrm_img.reshape(height, width, 3), field=ok.astype(np.uint8),
    )


def _light(scene: ColonScene, s, phi, normal, dirs, t, options: RenderOptions):
    """The image formation at m wall points (module doc): s, phi (m,) tube coordinates (mm,
    rad), normal (m, 3) unit, into the lumen, dirs (m, 3) unit rays from the camera, t (m,)
    distances, mm. Returns shading (m,), albedo (m, 3), specular (m,), linear RGB (m, 3)."""
    cos = np.clip(-np.einsum("ij,ij->i", normal, dirs), 0.0, 1.0)
    falloff = (options.light_mm / t) ** 2
    shading = np.clip(cos * falloff, 0.0, 1.0)
    albedo = scene.texture.albedo(s, phi)
    wet = scene.texture.wetness(s, phi)
    specular = np.clip(options.specular * wet * cos ** options.shininess * falloff, 0.0, 1.0)
    linear = albedo * np.asarray(options.light_rgb) * shading[:, None] + specular[:, None]
    return shading, albedo, specular, linear


def _hidden_from(scene: ColonScene, centre: np.ndarray, pts: np.ndarray, bundles) -> np.ndarray:
    """(m,) bool: the segment from `centre` to each wall point crosses the wall first."""
    vec = pts - centre
    dist = np.linalg.norm(vec, axis=-1)
    dirs = vec / dist[:, None]
    # Stop short of the point itself: the wall around it is at grazing incidence there.
    reach = dist - np.maximum(0.3, 0.01 * dist)
    res = trace_rays(scene, centre, dirs, np.maximum(reach, 0.0), bundles=bundles)
    return res.hit & (reach > 0)


def _encode(linear: np.ndarray, in_field: np.ndarray, options: RenderOptions, seed: int) -> np.ndarray:
    """Linear RGB (H, W, 3) -> uint8 with vignetting, exposure, gamma and sensor noise."""
    h, w = in_field.shape
    if options.vignetting:
        du = np.arange(w) - (w - 1) / 2.0
        dv = np.arange(h) - (h - 1) / 2.0
        r2 = (du[None, :] ** 2 + dv[:, None] ** 2) / (0.25 * (w * w + h * h))
        linear = linear * (1.0 - options.vignetting * r2)[..., None]
    value = 255.0 * np.clip(linear * options.exposure, 0.0, 1.0) ** (1.0 / options.gamma)
    if options.noise:
        rng = np.random.default_rng(seed)
        sigma = np.sqrt(options.read_noise ** 2 + options.shot_noise ** 2 * value)
        value = value + sigma * rng.standard_normal(value.shape)
    rgb = np.clip(np.rint(value), 0, 255).astype(np.uint8)
    rgb[~in_field] = 0
    return rgb


def render_sequence(scene: ColonScene, camera, path: CameraPath, *, seed: int, field: str = "circle",
                    options: RenderOptions = RenderOptions()) -> Iterator[RenderedFrame]:
    """Render every pose of `path`, one frame at a time (never the whole clip in memory).

    Frame i is `render_frame(scene, camera, path.poses[i], seed=frame_seed(seed, i),
    field=field, options=options, next_pose=path.poses[i + 1])` (no next pose for the last).
    """
    yield from sequence_of(render_frame, scene, camera, path, seed=seed, field=field, options=options)


def sequence_of(render_one, scene: ColonScene, camera, path: CameraPath, *, seed: int, field: str,
                options: RenderOptions) -> Iterator[RenderedFrame]:
    """`render_sequence` with `render_one` (render_frame's signature) making each frame: frame
    i seeded with frame_seed(seed, i), with the next pose for occlusion (none for the last)."""
    n = len(path)
    for i in range(n):
        yield render_one(scene, camera, path.poses[i], seed=frame_seed(seed, i), field=field,
                         options=options, next_pose=path.poses[i + 1] if i + 1 < n else None)
