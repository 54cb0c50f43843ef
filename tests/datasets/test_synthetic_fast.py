"""The fast renderer (datasets/synthetic/fast.py) against the reference (render.py), and its
ground truth against itself across frames, through the pinhole, fisheye and C3VD cameras."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from prism.datasets.synthetic import RenderOptions, make_path, render_frame
from prism.datasets.synthetic.fast import render_frame_fast, render_sequence_fast
from prism.datasets.synthetic.render import frame_seed
from prism.core.cameras import PinholeRadTan
from prism.datasets.c3vd import C3VD_CAMERA
from prism.core.errors import InputError
from tests.datasets.test_synthetic_render import CAMERAS, FIELDS_OF_FRAME, path, scene  # noqa: F401 (fixtures)

# The reference's tests' cameras, scene and path (same sizes, the same colon).
CLEAN = RenderOptions.clean()


@pytest.fixture(scope="module")
def pairs(scene, path):
    """Clean renders of one pose by both renderers, per camera, with the previous pose as the
    next one (moving backwards uncovers nothing and hides the wall behind folds)."""
    out = {}
    for name, cam in CAMERAS.items():
        args = dict(seed=11, options=CLEAN, next_pose=path.poses[2])
        out[name] = (render_frame(scene, cam, path.poses[3], **args),
                     render_frame_fast(scene, cam, path.poses[3], **args))
    return out


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / mse))


def depth_jumps(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels next to a 4-neighbour whose depth differs by more than 1 mm and 10%,
    or that is not valid (fold contours and the field's edge; a smooth wall seen obliquely
    changes by less between neighbours even at these small sizes)."""
    d = np.where(valid > 0, depth, np.inf).astype(np.float64)
    out = np.zeros(d.shape, dtype=bool)
    for axis in (0, 1):
        with np.errstate(invalid="ignore"):
            near = np.minimum(d[1:] if axis == 0 else d[:, 1:], d[:-1] if axis == 0 else d[:, :-1])
            step = ~(np.abs(np.diff(d, axis=axis)) <= np.maximum(1.0, 0.1 * near))
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        out[tuple(lo)] |= step
        out[tuple(hi)] |= step
    return out


# ---------------------------------------------------------------- agreement with the reference
@pytest.mark.parametrize("name", list(CAMERAS))
def test_clean_images_agree_with_the_reference(pairs, name):
    ref, fast = pairs[name]
    assert psnr(ref.rgb, fast.rgb) >= 35.0
    # The valid masks differ at most on a few contour pixels.
    assert np.sum(ref.valid != fast.valid) <= 0.002 * ref.valid.sum()
    assert np.array_equal(ref.field, fast.field)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_depth_agrees_with_the_reference_within_0_1_mm(pairs, name):
    ref, fast = pairs[name]
    both = (ref.valid > 0) & (fast.valid > 0)
    diff = np.abs(ref.depth.astype(np.float64) - fast.depth)
    # Away from contours every pixel agrees; on a contour (a ray grazing a fold's crest) the
    # two may pick different sides of it, which must stay rare.
    smooth = both & ~depth_jumps(ref.depth, ref.valid)
    assert smooth.sum() > 0.8 * both.sum()
    assert diff[smooth].max() <= 0.1
    assert np.sum(both & (diff > 0.1)) <= 0.002 * both.sum()
    assert np.median(diff[both]) < 1e-3


@pytest.mark.parametrize("name", list(CAMERAS))
def test_fold_edges_are_the_reference_s_within_one_pixel(pairs, name):
    ref, fast = pairs[name]
    e_ref, e_fast = ref.fold_edges > 0, fast.fold_edges > 0
    assert e_ref.sum() > 50
    # Chebyshev distance <= 1 px both ways: every edge pixel of one has one of the other in
    # its 3x3 neighbourhood.
    grown_ref = ndimage.binary_dilation(e_ref, structure=np.ones((3, 3), bool))
    grown_fast = ndimage.binary_dilation(e_fast, structure=np.ones((3, 3), bool))
    assert not (e_fast & ~grown_ref).any()
    assert not (e_ref & ~grown_fast).any()


def _segment_min_f(scene, centre, point) -> float:
    """The smallest f along the segment from `centre` to just before `point` (the reference's
    margin, max(0.3 mm, 1%)), sampled every 5 um: < 0 where the wall hides the point."""
    vec = point - centre
    dist = float(np.linalg.norm(vec))
    reach = dist - max(0.3, 0.01 * dist)
    t = np.arange(0.0, reach, 0.005)
    return float(scene.surface_residual(centre + np.outer(t, vec / dist)).min())


@pytest.mark.parametrize("name", list(CAMERAS))
def test_occlusion_agrees_with_the_reference_or_with_the_wall(scene, path, pairs, name):
    ref, fast = pairs[name]
    o_ref, o_fast = ref.occlusion > 0, fast.occlusion > 0
    assert o_ref.sum() > 5  # the backward step hides some wall
    assert set(np.unique(fast.occlusion)) <= {0, 255}
    assert not (o_fast & (fast.valid == 0)).any()
    assert (o_ref & o_fast).sum() >= 0.9 * o_ref.sum()
    # Where they differ, a dense walk along the segment to the next camera centre decides:
    # the fast verdict matches it (the reference's march can step past a segment that dips
    # < 0.1 mm into a fold's crest), unless the segment only grazes the wall: |f| < 30 um,
    # below what either renderer resolves (one such pixel here dips 21 um, unmarked).
    cam = CAMERAS[name]
    centre = path.poses[2][:3, 3]
    v, u = np.nonzero(o_ref ^ o_fast)
    assert v.size <= 0.5 * o_ref.sum()
    rays = cam.unproject(np.stack([u, v], axis=-1).astype(np.float64))
    pts = rays / rays[:, 2:3] * fast.depth[v, u].astype(np.float64)[:, None]
    world = pts @ fast.pose[:3, :3].T + fast.pose[:3, 3]
    for k in range(v.size):
        low = _segment_min_f(scene, centre, world[k])
        if abs(low) > 0.03:
            assert (low < 0) == o_fast[v[k], u[k]], (u[k], v[k], low)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_normals_shading_and_albedo_agree_with_the_reference(pairs, name):
    ref, fast = pairs[name]
    both = (ref.valid > 0) & (fast.valid > 0) & ~depth_jumps(ref.depth, ref.valid)
    # The fast normals are interpolated over the mesh's triangles (the reference's are exact).
    cos = np.einsum("ijk,ijk->ij", ref.normals, fast.normals)[both]
    assert np.median(cos) > np.cos(np.radians(0.5))
    assert np.percentile(cos, 1) > np.cos(np.radians(5.0))
    assert np.abs(ref.shading - fast.shading)[both].max() < 0.05
    assert np.median(np.abs(ref.albedo - fast.albedo)[both]) < 1e-3


def test_noise_and_vignetting_are_the_reference_s(scene, path):
    # The fast renderer draws its own normals (jit_noise), not default_rng's bits. The same
    # image formation then shows as: without noise, the reference's image (vignetting and
    # exposure); with it, the same spread between two seeds (the noise's power, 0.3 dB ~ 7
    # standard errors of a PSNR over these 23k values), and a fast frame as far from the
    # reference's as another seed of the reference is.
    cam = CAMERAS["pinhole-radtan"]
    quiet = RenderOptions(occlusion=False, noise=False)
    ref_quiet = render_frame(scene, cam, path.poses[1], seed=4, options=quiet)
    assert psnr(ref_quiet.rgb, render_frame_fast(scene, cam, path.poses[1], seed=4, options=quiet).rgb) >= 35.0
    ref, ref2, fast, fast2 = (render(scene, cam, path.poses[1], seed=seed, options=RenderOptions(occlusion=False))
                              for render in (render_frame, render_frame_fast) for seed in (4, 5))
    between = psnr(ref.rgb, ref2.rgb)
    assert abs(psnr(fast.rgb, fast2.rgb) - between) < 0.3
    assert psnr(ref.rgb, fast.rgb) > between - 0.3
    clean = render_frame_fast(scene, cam, path.poses[1], seed=4, options=CLEAN)
    assert psnr(clean.rgb, fast.rgb) < 35.0  # noise and vignetting are really there


# ---------------------------------------------------------------- self-consistency
def _reproject(a, b, cam):
    """Frame a's valid, not-occluded pixels mapped into frame b with a's depth and both poses.

    Returns (z_pred, u_b, v_b, src): their z-depth in b's camera (mm), where they land in b
    (pixels) and their (v, u) in a; only points that land inside b's image.
    """
    v, u = np.nonzero((a.valid > 0) & (a.occlusion == 0))
    rays = cam.unproject(np.stack([u, v], axis=-1).astype(np.float64))
    pts = rays / rays[:, 2:3] * a.depth[v, u].astype(np.float64)[:, None]
    world = pts @ a.pose[:3, :3].T + a.pose[:3, 3]
    in_b = (world - b.pose[:3, 3]) @ b.pose[:3, :3]
    uv = cam.project(in_b)
    w, h = b.depth.shape[1], b.depth.shape[0]
    inside = np.isfinite(uv).all(axis=-1) & (uv[:, 0] >= 1) & (uv[:, 0] < w - 2) & (uv[:, 1] >= 1) & (uv[:, 1] < h - 2)
    return in_b[inside, 2], uv[inside, 0], uv[inside, 1], (v[inside], u[inside])


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray):
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    if img.ndim == 3:
        fu, fv = fu[:, None], fv[:, None]
    a, b, c, d = img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]
    return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv


@pytest.fixture(scope="module")
def sequences(scene):
    """Clean frames 0..2 of a C3VD-like slow path (0.5 mm a frame) at 160x128, per camera."""
    w, h = 160, 128
    cams = {"pinhole-radtan": PinholeRadTan(w, h, fx=66.7, fy=67.4, cx=79.3, cy=63.6, k1=-0.25, k2=0.06,
                                            p1=0.001, p2=-0.0015),
            "omnidirectional": C3VD_CAMERA.scaled(w / 1350, h / 1080)}
    slow = make_path(scene, 3, 0.5, seed=8)
    return {name: (cam, list(render_sequence_fast(scene, cam, slow, seed=2, options=CLEAN)))
            for name, cam in cams.items()}


@pytest.mark.parametrize("name", ["pinhole-radtan", "omnidirectional"])
@pytest.mark.parametrize("step", [1, -1])
def test_depth_reprojects_into_the_next_frame_within_0_05_mm(sequences, name, step):
    cam, frames = sequences[name]
    a, b = (frames[0], frames[1]) if step == 1 else (frames[1], frames[0])
    z_pred, ub, vb, _ = _reproject(a, b, cam)
    d = b.depth.astype(np.float64)
    # Bilinear interpolation of b's depth is itself exact to ~0.01 mm only where b's depth is
    # locally nearly affine: all four corners valid and second differences below 0.05 mm.
    second = np.zeros(d.shape)
    second[1:-1, :] = np.maximum(second[1:-1, :], np.abs(d[2:, :] - 2 * d[1:-1, :] + d[:-2, :]))
    second[:, 1:-1] = np.maximum(second[:, 1:-1], np.abs(d[:, 2:] - 2 * d[:, 1:-1] + d[:, :-2]))
    good = (ndimage.minimum_filter(b.valid, size=3) > 0) & (second < 0.05)
    u0, v0 = np.floor(ub).astype(int), np.floor(vb).astype(int)
    flat = good[v0, u0] & good[v0, u0 + 1] & good[v0 + 1, u0] & good[v0 + 1, u0 + 1]
    assert flat.sum() > 0.3 * z_pred.size > 1000
    err = np.abs(_bilinear(d, ub, vb) - z_pred)[flat]
    assert err.max() <= 0.05


@pytest.mark.parametrize("name", ["pinhole-radtan", "omnidirectional"])
def test_clean_images_are_photometrically_consistent_across_frames(sequences, name):
    # The texture is fixed to the wall and the light moves with the camera: frame 1's colour
    # at a point equals the image formation applied to frame 0's albedo there, lit as frame 1
    # lights it (its stored shading and specular term).
    cam, frames = sequences[name]
    a, b = frames[0], frames[1]
    _, ub, vb, src = _reproject(a, b, cam)
    jumps = depth_jumps(b.depth, b.valid)
    u0, v0 = np.floor(ub).astype(int), np.floor(vb).astype(int)
    keep = ~(jumps[v0, u0] | jumps[v0, u0 + 1] | jumps[v0 + 1, u0] | jumps[v0 + 1, u0 + 1])
    assert keep.sum() > 1000
    albedo_b = _bilinear(b.albedo.astype(np.float64), ub, vb)[keep]
    albedo_a = a.albedo[src].astype(np.float64)[keep]
    assert np.median(np.abs(albedo_b - albedo_a)) < 0.005
    opts = CLEAN
    shade = _bilinear(b.shading.astype(np.float64), ub, vb)[keep]
    spec = _bilinear(b.specular.astype(np.float64), ub, vb)[keep]
    linear = albedo_a * np.asarray(opts.light_rgb) * shade[:, None] + spec[:, None]
    predicted = 255.0 * np.clip(linear * opts.exposure, 0, 1) ** (1 / opts.gamma)
    seen = _bilinear(b.rgb.astype(np.float64), ub, vb)[keep]
    err = np.abs(predicted - seen)
    assert np.median(err) < 1.0
    assert np.percentile(err, 90) < 4.0


# ---------------------------------------------------------------- contract
def test_frames_have_the_reference_s_fields_shapes_and_dtypes(pairs):
    ref, fast = pairs["omnidirectional"]
    for name in FIELDS_OF_FRAME:
        x, y = getattr(ref, name), getattr(fast, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
    assert np.array_equal(fast.pose, ref.pose)
    assert np.array_equal(fast.depth > 0, fast.valid == 1)
    assert fast.depth.max() <= 120.0


def test_same_arguments_give_byte_identical_frames(scene, path):
    cam = CAMERAS["kannala-brandt"]
    a = render_frame_fast(scene, cam, path.poses[1], seed=4, next_pose=path.poses[2])
    b = render_frame_fast(scene, cam, path.poses[1], seed=4, next_pose=path.poses[2])
    for name in FIELDS_OF_FRAME:
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def test_sequence_frames_equal_frames_rendered_alone(scene, path):
    cam = CAMERAS["pinhole-radtan"]
    seq = list(render_sequence_fast(scene, cam, path, seed=9, field="octagon"))
    alone = render_frame_fast(scene, cam, path.poses[4], seed=frame_seed(9, 4), field="octagon",
                              next_pose=path.poses[5])
    for name in FIELDS_OF_FRAME:
        assert getattr(seq[4], name).tobytes() == getattr(alone, name).tobytes(), name
    assert not seq[-1].occlusion.any()


def test_the_occlusion_raster_s_window_changes_no_verdict(scene, path, monkeypatch):
    """The occlusion raster is drawn only in the window where the hits fall
    (jit_pixels.occlusion_targets): the same occlusion as the whole grid's, byte for byte, on
    every camera, the next centre ahead and behind."""
    import prism.datasets.synthetic.fast as fast

    targets = fast.occlusion_targets

    def whole_grid(*args):
        targets(*args)  # fills the points' cells and distances
        return 0, 0, args[3], args[4]

    frames = []
    for name, cam in CAMERAS.items():
        for i, j in ((1, 2), (3, 2), (4, 5)):
            args = dict(seed=2, options=CLEAN, next_pose=path.poses[j])
            windowed = render_frame_fast(scene, cam, path.poses[i], **args).occlusion
            with monkeypatch.context() as patch:
                patch.setattr(fast, "occlusion_targets", whole_grid)
                whole = render_frame_fast(scene, cam, path.poses[i], **args).occlusion
            np.testing.assert_array_equal(windowed, whole, err_msg=f"{name} {i} -> {j}")
            frames.append(int((whole > 0).sum()))
    assert sum(n > 0 for n in frames) >= len(frames) // 2, frames  # the test sees occlusion


def test_a_camera_outside_the_colon_is_refused_like_the_reference(scene, path):
    pose = path.poses[0].copy()
    pose[:3, 3] += 60.0 * pose[:3, 0]  # 60 mm sideways: through the wall
    with pytest.raises(InputError, match="not inside the colon"):
        render_frame_fast(scene, CAMERAS["pinhole-radtan"], pose, seed=0)
    with pytest.raises(InputError, match="pose_c2w"):
        render_frame_fast(scene, CAMERAS["pinhole-radtan"], np.eye(3), seed=0)


# ---------------------------------------------------------------- the writers' renderer switch
def test_the_synth_commands_renderer_list_is_the_writers():
    from prism.datasets.synthetic.writers import RENDERERS
    from prism.cli.data import synth

    assert synth.RENDERERS == RENDERERS == ("fast", "reference")


def test_clips_are_planned_for_the_fast_renderer_unless_asked_otherwise():
    from prism.datasets.synthetic.writers import plan_clips

    assert {c.request.renderer for c in plan_clips("segcol", 2, 3, (32, 24))} == {"fast"}
    assert {c.request.renderer for c in plan_clips("segcol", 2, 3, (32, 24), renderer="reference")} == {"reference"}
    with pytest.raises(InputError, match="--renderer: expected one of fast, reference, got 'gpu'"):
        plan_clips("segcol", 1, 3, (32, 24), renderer="gpu")


@pytest.mark.parametrize("renderer, render", [("fast", render_frame_fast), ("reference", render_frame)])
def test_a_clip_frame_is_its_renderer_s_frame(renderer, render):
    from prism.datasets.synthetic.writers import plan_clips, render_clip_frame
    from prism.datasets.synthetic.writers.common import scene_and_path

    (clip,) = plan_clips("c3vd", 1, 3, (48, 40), renderer=renderer)
    scene, clip_path = scene_and_path(clip.request)
    got = render_clip_frame(clip.request, 1, (scene, clip_path))
    want = render(scene, clip.request.camera, clip_path.poses[1], seed=frame_seed(clip.request.seed, 1),
                  field=clip.request.field, next_pose=clip_path.poses[2])
    for name in ("rgb", "depth", "occlusion", "fold_edges"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_synth_refuses_an_unknown_renderer(tmp_path):
    from typer.testing import CliRunner

    import prism.cli.data  # noqa: F401  (registers the commands)
    from prism.cli.app import app

    result = CliRunner().invoke(app, ["synth", "segcol", str(tmp_path / "out"), "--clips", "1", "--frames", "1",
                                      "--size", "32x24", "--renderer", "gpu"])
    assert result.exit_code != 0
    assert "--renderer: expected one of fast, reference, got 'gpu'" in result.output + result.stderr
    assert not (tmp_path / "out").exists()
