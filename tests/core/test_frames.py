"""Frame operations: crops, camera fitting, and the resampling of colour, depth and labels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from prism.core.cameras import PinholeRadTan
from prism.datasets.hyperkvasir import paper_target_pinhole
from prism.core.errors import InputError
from prism.core.frames import Crop, center_square_crop, field_crop, fit_camera, plan_frames


def test_centre_square_crop_is_the_shorter_side_centred():
    assert center_square_crop(720, 576) == Crop(72, 0, 576, 576)
    assert center_square_crop(1350, 1080) == Crop(135, 0, 1080, 1080)
    assert center_square_crop(480, 640) == Crop(0, 80, 480, 480)


def test_auto_crop_centres_on_an_off_centre_field_and_ignores_thin_text():
    image = np.zeros((300, 400), np.uint8)
    cv2.circle(image, (250, 150), 100, 200, -1)
    cv2.putText(image, "ID 1234", (2, 20), cv2.FONT_HERSHEY_PLAIN, 1.0, 255, 1)
    crop = field_crop(image)
    assert crop.w == crop.h == 201
    assert abs(crop.x0 - 150) <= 1 and abs(crop.y0 - 50) <= 1
    assert field_crop(np.zeros((30, 40), np.uint8)) == center_square_crop(40, 30)


def test_fit_camera_rescales_a_calibration_of_the_same_aspect_and_rejects_another():
    camera = PinholeRadTan(1440, 1080, 720.0, 720.0, 719.5, 539.5, k1=-0.1)
    assert fit_camera(camera, 1440, 1080, "x") is camera
    half = fit_camera(camera, 720, 540, "x")
    assert (half.width, half.height, half.fx, half.cx, half.k1) == (720, 540, 360.0, 359.5, -0.1)
    with pytest.raises(InputError, match="another aspect ratio"):
        fit_camera(camera, 720, 720, "video.mp4")


def _pinhole_like_target(side: int, size: int) -> PinholeRadTan:
    """A distortion-free camera of a side x side image whose remap to paper_target_pinhole(size)
    is a pure rescale (same normalised K)."""
    t = paper_target_pinhole(size)
    s = side / size
    return PinholeRadTan(side, side, t.fx * s, t.fy * s, (t.cx + 0.5) * s - 0.5, (t.cy + 0.5) * s - 0.5)


def test_without_camera_colour_is_an_area_resize_of_the_crop():
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    plan = plan_frames(160, 120, center_square_crop(160, 120), 48)
    expected = cv2.resize(frame[:, 20:140], (48, 48), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(plan.rgb(frame), expected)
    assert plan.K is None and plan.geometric_valid.all()


@pytest.mark.parametrize("crop_side, size, pre_side", [
    (576, 288, 576),    # Hyper-Kvasir's crop: already 2x the target, no pre-downscale
    (540, 288, 540),    # half-resolution C3VD: smaller than 2x, none either
    (1080, 288, 540),   # EndoMapper, SegCol, full C3VD: a whole factor 2 (1.875x the target)
    (2160, 288, 540),   # 4K: a whole factor 4
    (1024, 288, 512),
    (720, 288, 576),    # a whole factor would leave 1.25x: the fractional 2x instead
    (1082, 288, 541),
    (1081, 288, 576),   # 1081 / 2 is not whole: fractional
])
def test_the_pre_downscale_uses_a_whole_factor_where_one_leaves_enough(crop_side, size, pre_side):
    from prism.core.frames import pre_scaled_side

    assert pre_scaled_side(crop_side, size) == pre_side


@pytest.mark.parametrize("side, pre_side", [(600, 150), (610, 192)])
def test_undistorting_a_pure_rescale_matches_an_area_resize(side, pre_side):
    # A remap whose table is a plain rescale must give (almost) the area-resized image: the
    # pre-downscale (by a whole factor for 600 px, a fractional one for 610 px) and the
    # table's pixel-centre geometry are right.
    rng = np.random.default_rng(2)
    frame = cv2.GaussianBlur(rng.integers(0, 255, (side, side, 3), dtype=np.uint8), (0, 0), 4)
    camera = _pinhole_like_target(side, 96)
    plan = plan_frames(side, side, Crop(0, 0, side, side), 96, camera, paper_target_pinhole(96))
    assert plan.pre_side == pre_side
    out = plan.rgb(frame).astype(float)
    expected = cv2.resize(frame, (96, 96), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(out - expected)[2:-2, 2:-2].mean() < 1.0
    np.testing.assert_allclose(plan.K, paper_target_pinhole(96).K)


@pytest.mark.parametrize("with_camera", [False, True])
def test_one_pixel_lines_survive_the_downscale(with_camera):
    side, size = 450, 64
    label = np.zeros((side, side), np.uint8)
    label[203, :] = 255  # horizontal, 1 px
    label[:, 311] = 255  # vertical, 1 px
    camera = _pinhole_like_target(side, size) if with_camera else None
    target = paper_target_pinhole(size) if with_camera else None
    plan = plan_frames(side, side, Crop(0, 0, side, side), size, camera, target)
    out = plan.label(label)
    assert set(np.unique(out)) <= {0, 1}
    row = int(round((203 + 0.5) * size / side - 0.5))
    col = int(round((311 + 0.5) * size / side - 0.5))
    band_rows = out[max(0, row - 1):row + 2, 2:-2]
    band_cols = out[2:-2, max(0, col - 1):col + 2]
    assert band_rows.max(axis=0).all() and band_cols.max(axis=1).all()  # unbroken lines
    assert out.sum() <= 3 * 2 * size  # and still thin
    # The bilinear resize the label must not go through loses most of the line.
    lossy = cv2.resize(label, (size, size), interpolation=cv2.INTER_LINEAR) > 127
    assert not lossy[max(0, row - 1):row + 2].max(axis=0).all()


def test_depth_is_never_blended_across_an_edge_and_unknown_stays_unknown():
    side, size = 400, 64
    depth = np.full((side, side), 80.0, np.float32)
    depth[:, :170] = 20.0  # a fold in front of the wall
    depth[:60, :60] = 0.0  # unknown
    camera = PinholeRadTan(side, side, 260.0, 258.0, 201.0, 197.5, k1=-0.2, k2=0.05)
    plan = plan_frames(side, side, Crop(0, 0, side, side), size, camera, paper_target_pinhole(size))
    out = plan.depth(depth)
    assert out.dtype == np.float32 and out.shape == (size, size)
    assert set(np.unique(out)) <= {0.0, 20.0, 80.0}
    assert (out == 0).any() and (out == 20).any() and (out == 80).any()
    assert out[0, 0] == 0.0  # the unknown corner


def test_plan_rejects_a_crop_outside_the_frame_and_a_camera_of_another_size():
    with pytest.raises(InputError, match="not a square inside"):
        plan_frames(100, 80, Crop(30, 0, 80, 80), 32)
    with pytest.raises(InputError, match="describes 50x40 frames"):
        plan_frames(100, 80, Crop(10, 0, 80, 80), 32, PinholeRadTan(50, 40, 40.0, 40.0, 25.0, 20.0),
                    paper_target_pinhole(32))


def test_plans_are_reused_for_the_same_camera_and_rebuilt_for_another():
    from prism.core import frames

    frames._plans.clear()
    camera = PinholeRadTan(640, 480, 300.0, 300.0, 320.0, 240.0, k1=-0.2)
    crop = center_square_crop(640, 480)
    first = plan_frames(640, 480, crop, 96, camera, paper_target_pinhole(96))
    same = plan_frames(640, 480, crop, 96, PinholeRadTan(640, 480, 300.0, 300.0, 320.0, 240.0, k1=-0.2),
                       paper_target_pinhole(96))
    assert same is first
    other = plan_frames(640, 480, crop, 96, PinholeRadTan(640, 480, 300.0, 300.0, 320.0, 240.0, k1=-0.1),
                        paper_target_pinhole(96))
    assert other is not first
    assert not np.array_equal(other._label_maps[0], first._label_maps[0])
    # A shared plan cannot be changed by one clip behind the others' backs.
    with pytest.raises(ValueError):
        first.geometric_valid[0, 0] = 0
    # What a reused plan produces is what a freshly built one produces.
    image = np.random.default_rng(0).integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    frames._plans.clear()
    fresh = plan_frames(640, 480, crop, 96, camera, paper_target_pinhole(96))
    assert fresh is not first
    np.testing.assert_array_equal(fresh.rgb(image), first.rgb(image))
    for k in range(2 * frames.PLAN_CACHE_SIZE):
        plan_frames(640, 480, crop, 96, PinholeRadTan(640, 480, 300.0 + k, 300.0, 320.0, 240.0),
                    paper_target_pinhole(96))
    assert len(frames._plans) == frames.PLAN_CACHE_SIZE


# ------------------------------------------------------------------ colour from 4:2:0 planes
#: ITU-R BT.601 and BT.709 (Kr, Kb), written out independently of the code under test.
_KR_KB = {"bt601": (0.299, 0.114), "bt709": (0.2126, 0.0722)}


def _scene(width: int, height: int, seed: int = 0) -> np.ndarray:
    """Float RGB (H, W, 3): a smooth colourful background with sharp edges (a disc, a bar)."""
    rng = np.random.default_rng(seed)
    rgb = cv2.GaussianBlur(rng.uniform(30, 220, (height, width, 3)).astype(np.float32), (0, 0), 6)
    cv2.circle(rgb, (width // 2, height // 2), height // 5, (220.0, 40.0, 60.0), -1)
    rgb[:, width // 3:width // 3 + 7] = (30.0, 200.0, 90.0)
    return rgb


def _yuv_frame(scene: np.ndarray, matrix: str = "bt601", full_range: bool = False):
    """The scene as a PyAV 4:2:0 frame, as an encoder makes it: BT.601 or BT.709, limited range
    (Y 16-235, Cb/Cr 16-240) or full range (yuvj420p), chroma averaged over 2x2 blocks, and the
    frame tagged with its colour space."""
    import av

    kr, kb = _KR_KB[matrix]
    height, width = scene.shape[:2]
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    luma = kr * r + (1 - kr - kb) * g + kb * b
    ys, cs, y0 = (1.0, 1.0, 0.0) if full_range else (219 / 255, 224 / 255, 16.0)
    y = y0 + ys * luma
    cb = 128 + cs * (b - luma) / (2 * (1 - kb))
    cr = 128 + cs * (r - luma) / (2 * (1 - kr))
    half = lambda c: cv2.resize(c, (width // 2, height // 2), interpolation=cv2.INTER_AREA)
    planes = [np.clip(np.rint(p), 0, 255).astype(np.uint8) for p in (y, half(cb), half(cr))]
    frame = av.VideoFrame.from_ndarray(np.concatenate([p.reshape(-1) for p in planes]).reshape(-1, width),
                                       format="yuvj420p" if full_range else "yuv420p")
    frame.colorspace = 1 if matrix == "bt709" else 5
    return frame


def _scene_stored(scene: np.ndarray, plan) -> np.ndarray:
    """The scene itself through the plan's geometry, in float: what the stored image shows."""
    c = plan.crop
    crop = scene[c.y0:c.y0 + c.h, c.x0:c.x0 + c.w]
    if not plan.undistorts:
        return cv2.resize(crop, (plan.size, plan.size), interpolation=cv2.INTER_AREA)
    if plan.pre_side != c.w:
        crop = cv2.resize(crop, (plan.pre_side, plan.pre_side), interpolation=cv2.INTER_AREA)
    return cv2.remap(crop, *plan._label_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _psnr_inside(out: np.ndarray, truth: np.ndarray, plan) -> float:
    inside = cv2.erode(plan.geometric_valid, np.ones((3, 3), np.uint8)).astype(bool)
    error = (out.astype(np.float64) - truth)[inside]
    return 10 * np.log10(255.0 ** 2 / np.mean(error ** 2))


@pytest.mark.parametrize("width, height, size, camera", [
    (720, 576, 288, "hyperkvasir"),   # undistorted from the 576 px crop (no pre-downscale)
    (1440, 1080, 288, "pinhole"),     # pre-downscaled 1080 -> 576, then undistorted
    (720, 576, 96, None),             # no camera: an area resize of the crop
])
def test_colour_from_planes_is_closer_to_the_scene_than_converting_first(width, height, size, camera):
    from prism.datasets.hyperkvasir import default_camera
    from prism.core.decode import Yuv420

    scene = _scene(width, height)
    frame = _yuv_frame(scene)
    cam = None
    if camera == "hyperkvasir":
        cam = default_camera(width, height)
    elif camera == "pinhole":  # a distorted pinhole over the whole frame
        t = _pinhole_like_target(height, size)
        cam = PinholeRadTan(width, height, t.fx, t.fy, width / 2 - 0.5, height / 2 - 0.5, k1=-0.2, k2=0.05)
    crop = center_square_crop(width, height)
    plan = plan_frames(width, height, crop, size, cam, paper_target_pinhole(size) if cam is not None else None)
    assert plan.resamples_planes and (plan.pre_side != crop.w) == (camera == "pinhole")
    out = plan.rgb_from_yuv(Yuv420.of(frame))
    assert out.shape == (size, size, 3) and out.dtype == np.uint8
    truth = _scene_stored(scene, plan)
    planes = _psnr_inside(out, truth, plan)
    # Converting the whole frame with PyAV (swscale) first, then resampling RGB (the old path).
    converted_first = _psnr_inside(plan.rgb(frame.to_ndarray(format="rgb24")), truth, plan)
    assert planes >= 38.0 and planes > converted_first, (planes, converted_first)
    # Outside the source the stored image is black, as the RGB path makes it.
    outside = cv2.erode((plan.geometric_valid == 0).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert not outside.any() or out[outside].max() == 0


def test_colour_from_planes_with_an_odd_crop_converts_the_frame_first():
    from prism.datasets.hyperkvasir import default_camera
    from prism.core.decode import Yuv420

    frame = _yuv_frame(_scene(720, 576, seed=3))
    plan = plan_frames(720, 576, Crop(71, 0, 576, 576), 288, default_camera(720, 576), paper_target_pinhole(288))
    assert not plan.resamples_planes
    np.testing.assert_array_equal(plan.rgb_from_yuv(Yuv420.of(frame)), plan.rgb(frame.to_ndarray(format="rgb24")))


def test_colour_from_planes_is_black_outside_the_source_as_the_rgb_path():
    from prism.core.decode import Yuv420

    t = _pinhole_like_target(576, 288)
    narrow = PinholeRadTan(720, 576, 1.3 * t.fx, 1.3 * t.fy, 359.5, 287.5)  # sees less than the target
    plan = plan_frames(720, 576, center_square_crop(720, 576), 288, narrow, paper_target_pinhole(288))
    outside = plan.geometric_valid == 0
    assert 0.1 < outside.mean() < 0.9
    out = plan.rgb_from_yuv(Yuv420.of(_yuv_frame(_scene(720, 576, seed=4))))
    far = cv2.erode(outside.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert far.any() and out[far].max() == 0


@pytest.mark.parametrize("matrix, full_range", [("bt709", False), ("bt601", True)])
def test_colour_from_planes_follows_the_frames_colour_space_and_range(matrix, full_range):
    # HD video is BT.709 (both real videos in ../shared/data are); MJPEG-like video full range.
    from prism.datasets.hyperkvasir import default_camera
    from prism.core.decode import Yuv420

    scene = _scene(720, 576, seed=5)
    frame = _yuv_frame(scene, matrix, full_range)
    plan = plan_frames(720, 576, center_square_crop(720, 576), 288, default_camera(720, 576), paper_target_pinhole(288))
    yuv = Yuv420.of(frame)
    assert yuv is not None and yuv.black == (0 if full_range else 16)
    truth = _scene_stored(scene, plan)
    planes = _psnr_inside(plan.rgb_from_yuv(yuv), truth, plan)
    converted_first = _psnr_inside(plan.rgb(frame.to_ndarray(format="rgb24")), truth, plan)  # PyAV honours the tags
    assert planes >= 38.0 and planes > converted_first, (planes, converted_first)
    # Read with the other matrix, the same planes are far off: the check tells them apart.
    from prism.core.decode import yuv_to_rgb_matrix

    yuv.matrix = yuv_to_rgb_matrix(5 if matrix == "bt709" else 1, full_range)
    assert _psnr_inside(plan.rgb_from_yuv(yuv), truth, plan) < planes - 6
