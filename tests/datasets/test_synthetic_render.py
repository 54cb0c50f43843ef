"""The procedural colon renderer: determinism, exact geometry, ground truth and camera paths."""

from __future__ import annotations

import numpy as np
import pytest

from prism.datasets.synthetic import (
    RenderOptions,
    field_mask,
    frame_seed,
    make_path,
    make_scene,
    render_frame,
    render_sequence,
    trace_rays,
)
from prism.core.cameras import KannalaBrandt, PinholeRadTan
from prism.datasets.c3vd import C3VD_CAMERA
from prism.core.errors import InputError

W, H = 96, 80
FIELDS_OF_FRAME = ("rgb", "depth", "pose", "valid", "occlusion", "fold_edges", "shading", "albedo",
                   "specular", "normals", "field")

CAMERAS = {
    "pinhole-radtan": PinholeRadTan(W, H, fx=40.0, fy=40.5, cx=47.3, cy=39.6, k1=-0.25, k2=0.06,
                                    p1=0.001, p2=-0.0015),
    "kannala-brandt": KannalaBrandt(W, H, fx=30.0, fy=30.2, cx=47.6, cy=39.4, k1=-0.05, k2=0.01,
                                    k3=-0.002, k4=0.0003),
    "omnidirectional": C3VD_CAMERA.scaled(W / 1350, H / 1080),
}
PINHOLE = PinholeRadTan(W, H, fx=40.0, fy=40.0, cx=(W - 1) / 2, cy=(H - 1) / 2)


@pytest.fixture(scope="module")
def scene():
    return make_scene(3, length_mm=600.0)


@pytest.fixture(scope="module")
def path(scene):
    return make_path(scene, 6, 2.0, seed=5)


@pytest.fixture(scope="module")
def frames(scene, path):
    """One frame per camera model at the same pose (with the next pose for occlusion)."""
    return {name: render_frame(scene, cam, path.poses[2], seed=11, next_pose=path.poses[3])
            for name, cam in CAMERAS.items()}


def world_points(frame, camera):
    """Wall points of the valid pixels, from depth, the camera and the pose alone."""
    v, u = np.nonzero(frame.valid)
    rays = camera.unproject(np.stack([u, v], axis=-1).astype(np.float64))
    cam_pts = rays / rays[:, 2:3] * frame.depth[v, u].astype(np.float64)[:, None]
    return cam_pts @ frame.pose[:3, :3].T + frame.pose[:3, 3], (v, u), rays


# ---------------------------------------------------------------- determinism
def test_same_seed_gives_byte_identical_frames(path):
    a = render_frame(make_scene(3, length_mm=600.0), PINHOLE, path.poses[1], seed=4, next_pose=path.poses[2])
    b = render_frame(make_scene(3, length_mm=600.0), PINHOLE, path.poses[1], seed=4, next_pose=path.poses[2])
    for name in FIELDS_OF_FRAME:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name


def test_different_noise_seeds_change_the_image_but_not_the_geometry(scene, path):
    a = render_frame(scene, PINHOLE, path.poses[0], seed=1)
    b = render_frame(scene, PINHOLE, path.poses[0], seed=2)
    assert not np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.shading, b.shading)


def test_different_scene_seeds_give_different_colons(path):
    a = make_scene(3, length_mm=600.0)
    b = make_scene(4, length_mm=600.0)
    assert not np.allclose(a.centre, b.centre)
    fa = render_frame(a, PINHOLE, make_path(a, 2, 2.0, seed=5).poses[0], seed=0)
    fb = render_frame(b, PINHOLE, make_path(b, 2, 2.0, seed=5).poses[0], seed=0)
    assert not np.array_equal(fa.depth, fb.depth)
    assert not np.array_equal(fa.albedo, fb.albedo)


def test_sequence_frames_equal_frames_rendered_alone(scene, path):
    seq = list(render_sequence(scene, PINHOLE, path, seed=9, field="octagon"))
    assert len(seq) == len(path)
    alone = render_frame(scene, PINHOLE, path.poses[4], seed=frame_seed(9, 4), field="octagon",
                         next_pose=path.poses[5])
    for name in FIELDS_OF_FRAME:
        assert getattr(seq[4], name).tobytes() == getattr(alone, name).tobytes(), name
    assert not seq[-1].occlusion.any()  # the last frame has no next pose
    assert frame_seed(9, 4) != frame_seed(9, 5) and frame_seed(9, 4) == frame_seed(9, 4)


# ---------------------------------------------------------------- geometry
@pytest.mark.parametrize("name", list(CAMERAS))
def test_depth_lies_on_the_wall_for_every_camera_model(scene, frames, name):
    frame = frames[name]
    assert frame.valid.mean() > 0.4
    pts, _, _ = world_points(frame, CAMERAS[name])
    residual = scene.surface_residual(pts)
    assert np.abs(residual).max() < 0.1


@pytest.mark.parametrize("name", list(CAMERAS))
def test_depth_is_positive_exactly_where_valid_and_capped(frames, name):
    frame = frames[name]
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (H, W)
    assert np.array_equal(frame.depth > 0, frame.valid == 1)
    assert frame.depth.max() <= 120.0
    assert np.array_equal(frame.rgb.shape, (H, W, 3)) and frame.rgb.dtype == np.uint8


def test_rays_that_reach_the_cap_see_nothing(scene, path):
    # With a 30 mm cap the far lumen has no wall: those pixels are invalid, depth 0.
    near = render_frame(scene, PINHOLE, path.poses[0], seed=0, options=RenderOptions(max_depth_mm=30.0))
    full = render_frame(scene, PINHOLE, path.poses[0], seed=0)
    assert near.depth.max() <= 30.0
    assert near.valid.sum() < full.valid.sum()
    both = near.valid.astype(bool)
    np.testing.assert_allclose(near.depth[both], full.depth[both], atol=1e-3)


@pytest.mark.parametrize("field", ["circle", "octagon"])
def test_valid_mask_is_zero_outside_the_scope_field(scene, path, field):
    frame = render_frame(scene, PINHOLE, path.poses[0], seed=0, field=field)
    outside = field_mask(W, H, field) == 0
    assert outside.sum() > 0
    assert not frame.valid[outside].any()
    assert not frame.depth[outside].any()
    assert not frame.rgb[outside].any()
    assert not frame.fold_edges[outside].any()
    assert frame.rgb[~outside].mean() > 20  # the field itself is lit


def test_field_masks_have_the_documented_shapes():
    circle = field_mask(200, 160, "circle")
    assert abs(circle.sum() - np.pi * 80**2) / (np.pi * 80**2) < 0.01
    assert circle[80, 0] == 0 and circle[80, 20] == 1 and circle[0, 100] == 1
    octagon = field_mask(200, 160, "octagon")
    assert octagon[0, 0] == 0 and octagon[80, 0] == 1 and octagon[0, 100] == 1
    assert field_mask(10, 8, "none").all()
    with pytest.raises(InputError):
        field_mask(10, 8, "hexagon")


def test_trace_rays_finds_the_wall_along_the_axis(scene):
    # From the centreline, looking across it in the normal direction, the wall is at rho = r(s, 0).
    s0 = 200.0
    c, t, n, b = scene.centreline(np.array([s0]))
    hits = trace_rays(scene, c[0], n, 100.0)
    assert hits.hit[0]
    assert abs(hits.t[0] - scene.radius_at(s0, 0.0)) < 1e-3
    assert abs(hits.s[0] - s0) < 1e-3


def test_depth_is_the_first_wall_crossing_along_each_ray(scene, frames):
    # A brute-force march with 0.05 mm steps finds no wall before the rendered depth.
    from prism.datasets.synthetic.trace import _evaluate

    frame = frames["kannala-brandt"]
    cam = CAMERAS["kannala-brandt"]
    v, u = np.nonzero(frame.field)
    pick = np.random.default_rng(0).choice(v.size, 150, replace=False)
    v, u = v[pick], u[pick]
    rays = cam.unproject(np.stack([u, v], -1).astype(np.float64))
    d = rays @ frame.pose[:3, :3].T
    o = frame.pose[:3, 3]
    t_end = np.where(frame.valid[v, u] > 0, frame.depth[v, u] / rays[:, 2], 120.0 / rays[:, 2]) - 0.01
    s0, _, _ = scene.tube_coordinates(o[None])
    s = np.full(v.size, s0[0])
    crossed = np.zeros(v.size, dtype=bool)
    for t in np.arange(0.0, t_end.max(), 0.05):
        act = t < t_end
        s[act], _, f = _evaluate(scene, o, d[act, 0], d[act, 1], d[act, 2], np.full(act.sum(), t), s[act], 2)
        crossed[np.nonzero(act)[0][f < 0]] = True
    assert not crossed.any()


# ---------------------------------------------------------------- ground truth maps
def test_shading_matches_point_light_falloff_times_cosine(scene, frames):
    frame = frames["pinhole-radtan"]
    pts, (v, u), rays = world_points(frame, CAMERAS["pinhole-radtan"])
    # Independent normal: numerical gradient of the wall's implicit function.
    h = 1e-3
    grad = np.stack([(scene.surface_residual(pts + h * e) - scene.surface_residual(pts - h * e)) / (2 * h)
                     for e in np.eye(3)], axis=-1)
    normal = grad / np.linalg.norm(grad, axis=-1, keepdims=True)
    to_cam = frame.pose[:3, 3] - pts
    dist = np.linalg.norm(to_cam, axis=-1)
    cos = np.clip(np.einsum("ij,ij->i", normal, to_cam / dist[:, None]), 0, 1)
    expected = np.clip(cos * (RenderOptions().light_mm / dist) ** 2, 0, 1)
    shading = frame.shading[v, u]
    assert shading.min() >= 0 and shading.max() <= 1
    assert np.abs(frame.shading[frame.valid == 0]).max() == 0
    assert np.median(np.abs(shading - expected)) < 1e-3
    assert np.mean(np.abs(shading - expected) < 0.02) > 0.99
    unclipped = expected < 0.95
    assert np.corrcoef(shading[unclipped], (cos / frame.depth[v, u] ** 2)[unclipped])[0, 1] > 0.9


def test_albedo_specular_and_normals_are_in_range(frames):
    frame = frames["kannala-brandt"]
    valid = frame.valid.astype(bool)
    assert 0 <= frame.albedo.min() and frame.albedo.max() <= 1
    assert 0 <= frame.specular.min() and frame.specular.max() <= 1
    # pink-red: red dominates the albedo
    mean = frame.albedo[valid].mean(axis=0)
    assert mean[0] > 1.5 * mean[1] and mean[0] > 1.5 * mean[2]
    norms = np.linalg.norm(frame.normals[valid], axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)
    # normals face the camera (they point into the lumen)
    v, u = np.nonzero(valid)
    rays = CAMERAS["kannala-brandt"].unproject(np.stack([u, v], -1).astype(np.float64))
    assert np.mean(np.einsum("ij,ij->i", frame.normals[valid], rays) < 0) > 0.99


def test_fold_edges_are_thin_lines_on_depth_or_crest_features(scene, frames):
    for name, frame in frames.items():
        edges = frame.fold_edges.astype(bool)
        assert edges.sum() >= 30, name
        assert not edges[frame.valid == 0].any(), name
        pad = np.pad(edges, 1)
        neighbours = pad[:-2, 1:-1].astype(int) + pad[2:, 1:-1] + pad[1:-1, :-2] + pad[1:-1, 2:]
        assert np.mean(neighbours[edges] <= 2) > 0.85, name
        assert edges.mean() < 0.1, name
        # Each labelled pixel is at a depth discontinuity (> 5% to a 4-neighbour in the field)
        # or its wall point lies within a fold width of that fold's crest line.
        depth = np.where(frame.valid > 0, frame.depth, np.inf).astype(np.float64)
        dpad = np.pad(depth, 1, constant_values=np.nan)
        fpad = np.pad(frame.field.astype(bool), 1)
        jump = np.zeros_like(edges)
        for sl in ((slice(0, -2), slice(1, -1)), (slice(2, None), slice(1, -1)),
                   (slice(1, -1), slice(0, -2)), (slice(1, -1), slice(2, None))):
            with np.errstate(invalid="ignore"):
                jump |= fpad[sl] & (np.abs(dpad[sl] - depth) > 0.05 * np.minimum(dpad[sl], depth))
        pts, (v, u), _ = world_points(frame, CAMERAS[name])
        on = edges[v, u]
        s, phi, _ = scene.tube_coordinates(pts[on])
        _, x, height, _ = scene.fold_coordinate(s, phi)
        crest = (np.abs(x) < 1.0) & (height >= 1.0)
        assert np.mean(jump[v[on], u[on]] | crest) > 0.95, name
        # and the wall bends there: normals vary much more across edge pixels than elsewhere
        n = frame.normals.astype(np.float64)
        dn = np.zeros((H, W))
        dn[:-1] += np.linalg.norm(n[1:] - n[:-1], axis=-1)
        dn[:, :-1] += np.linalg.norm(n[:, 1:] - n[:, :-1], axis=-1)
        rest = frame.valid.astype(bool) & ~edges
        assert np.median(dn[edges]) > 2 * np.median(dn[rest]), name


def test_occlusion_marks_wall_points_hidden_from_the_next_camera(scene, path):
    # Backing up (next pose behind) hides wall just beyond the folds' crests.
    frame = render_frame(scene, PINHOLE, path.poses[4], seed=0, next_pose=path.poses[0])
    occluded = frame.occlusion == 255
    assert set(np.unique(frame.occlusion)) <= {0, 255}
    assert occluded.sum() > 5
    assert not occluded[frame.valid == 0].any()
    pts, (v, u), _ = world_points(frame, PINHOLE)
    centre = path.poses[0][:3, 3]
    lam = np.linspace(0.0, 1.0, 400)[None, :, None]

    def min_residual(p):
        seg = centre + lam * (p[:, None, :] - centre)
        dist = np.linalg.norm(p - centre, axis=-1)
        keep = lam[0, :, 0][None, :] * dist[:, None] < dist[:, None] - np.maximum(0.3, 0.01 * dist)[:, None]
        res = scene.surface_residual(seg)
        return np.where(keep, res, np.inf).min(axis=1)

    occ = occluded[v, u]
    assert (min_residual(pts[occ]) < 0).all()
    sample = np.nonzero(~occ)[0][::40]
    assert (min_residual(pts[sample]) > -0.01).all()


# ---------------------------------------------------------------- cameras and paths
def test_same_pose_through_another_camera_sees_the_same_wall(scene, path):
    # An omnidirectional render and a pinhole render of one pose agree on depth and colour
    # wherever both see the same wall point (what undistortion is later compared against).
    omni, pin = CAMERAS["omnidirectional"], PINHOLE
    a = render_frame(scene, omni, path.poses[1], seed=0, field="none", options=RenderOptions.clean())
    b = render_frame(scene, pin, path.poses[1], seed=0, field="none", options=RenderOptions.clean())
    pts, (v, u), rays = world_points(a, omni)
    cam_pts = (pts - a.pose[:3, 3]) @ a.pose[:3, :3]
    uv = pin.project(cam_pts)
    x, y = uv[:, 0], uv[:, 1]
    inside = (x > 1) & (x < W - 2) & (y > 1) & (y < H - 2)
    x0, y0 = np.floor(x[inside]).astype(int), np.floor(y[inside]).astype(int)
    fx, fy = x[inside] - x0, y[inside] - y0
    patch_valid = b.valid[y0, x0] & b.valid[y0, x0 + 1] & b.valid[y0 + 1, x0] & b.valid[y0 + 1, x0 + 1]
    no_edge = ~(b.fold_edges[y0, x0] | b.fold_edges[y0 + 1, x0 + 1]).astype(bool)
    keep = patch_valid.astype(bool) & no_edge

    def bilinear(img):
        img = img.astype(np.float64)
        return ((1 - fx) * (1 - fy))[..., None] * img[y0, x0] + (fx * (1 - fy))[..., None] * img[y0, x0 + 1] + \
            ((1 - fx) * fy)[..., None] * img[y0 + 1, x0] + (fx * fy)[..., None] * img[y0 + 1, x0 + 1]

    z_b = bilinear(b.depth[..., None])[:, 0]
    z_a = cam_pts[inside, 2]
    assert keep.sum() > 1000
    rel = np.abs(z_b - z_a)[keep] / z_a[keep]
    assert np.median(rel) < 0.005
    diff = np.abs(bilinear(b.rgb) - a.rgb[v[inside], u[inside]].astype(np.float64))[keep]
    assert np.median(diff) < 4.0


@pytest.mark.parametrize("speed", [0.4, 4.5])
def test_consecutive_poses_move_at_the_asked_speed(scene, speed):
    p = make_path(scene, 25, speed, seed=2)
    steps = np.linalg.norm(np.diff(p.positions, axis=0), axis=-1)
    assert abs(steps.mean() - speed) / speed < 0.05
    assert np.abs(steps - speed).max() / speed < 0.01
    rot = p.poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rot, rot), np.broadcast_to(np.eye(3), rot.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-9)
    # the camera is inside the lumen, looks roughly down the centreline and rolls
    assert (scene.surface_residual(p.positions) > 2.0).all()
    _, tangent, _, _ = scene.centreline(p.s_mm)
    assert (np.einsum("ij,ij->i", rot[:, :, 2], tangent) > 0.7).all()


def test_paths_wobble_and_roll(scene):
    p = make_path(scene, 40, 4.0, seed=8)
    c, t, n, b = scene.centreline(p.s_mm)
    offset = p.positions - c
    assert np.linalg.norm(offset, axis=-1).max() > 0.5  # lateral wobble
    x_axis = p.poses[:, :3, 0]
    roll = np.arctan2(np.einsum("ij,ij->i", x_axis, b), np.einsum("ij,ij->i", x_axis, n))
    assert np.ptp(np.unwrap(roll)) > 0.05
    still = make_path(scene, 40, 4.0, seed=8, wobble=0.0)
    cs, _, _, _ = scene.centreline(still.s_mm)
    assert np.linalg.norm(still.positions - cs, axis=-1).max() < 1e-6


def test_invalid_inputs_raise_clear_errors(scene, path):
    with pytest.raises(InputError, match="length_mm"):
        make_path(scene, 1000, 6.0, seed=0)
    with pytest.raises(InputError, match="field"):
        render_frame(scene, PINHOLE, path.poses[0], seed=0, field="square")
    outside = path.poses[0].copy()
    outside[:3, 3] += 60.0 * outside[:3, 0]  # far through the wall, sideways
    with pytest.raises(InputError, match="inside the colon"):
        render_frame(scene, PINHOLE, outside, seed=0)
    skew = path.poses[0].copy()
    skew[:3, :3] *= 1.1
    with pytest.raises(InputError, match="rigid"):
        render_frame(scene, PINHOLE, skew, seed=0)
    with pytest.raises(InputError, match="seed"):
        make_scene(-1)
