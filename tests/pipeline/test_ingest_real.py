"""Ingest on real files (../shared/data; skipped when absent): SegCol clips with their fold
labels, a real laparoscopy video with a camera YAML, a real H.264 video with B-frames, the valid
mask of a video made from a real Hyper-Kvasir frame with its ScopeGuide inset, EndoMapper's real
field mask through its real calibration, and a C3VD sequence built from the real frame, poses,
calibration and field-of-view mask."""

from __future__ import annotations

import av
import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.datasets.hyperkvasir import default_camera
from prism.datasets.synthetic.writers.video import VideoWriter
from prism.datasets.c3vd import read_poses
from prism.core.cameras import PinholeRadTan, load_c3vd_calibration, save_camera_yaml
from prism.datasets.hyperkvasir import paper_target_pinhole
from prism.cli.app import app
from prism.core.decode import probe_video
from prism.core.frames import center_square_crop, plan_frames
from prism.pipeline.store import Store

runner = CliRunner()


def ingest(*args):
    return runner.invoke(app, ["ingest", *map(str, args)])


def _need(path):
    if not path.exists():
        pytest.skip(f"{path} absent")
    return path


def test_real_segcol_clips_ingest_with_their_fold_labels(shared_data, tmp_path):
    root = _need(shared_data / "segcol" / "input")
    out = tmp_path / "s.zarr"
    result = ingest("segcol", "--root", root, "--out", out, "--size", 96, "--workers", 1)
    assert result.exit_code == 0, result.stderr
    store = Store(out)
    assert store.clip_ids() == ["segcol-Seq_003_35920", "segcol-Seq_003_59280", "segcol-Seq_015_42000"]
    plan = plan_frames(640, 480, center_square_crop(640, 480), 96)
    tools_seen = False
    for clip in store.clips():
        assert clip.n_frames == 10
        folder = root / clip.clip_id.removeprefix("segcol-")
        label = cv2.imread(str(folder / "segm_maps" / f"{folder.name}_segm_map_0.png"), cv2.IMREAD_UNCHANGED)
        stored = clip.read("edge_label", 0)
        np.testing.assert_array_equal(stored, plan.label(label == 255))  # fold edges only
        assert stored.sum() > 50
        tools_seen |= bool(((label > 0) & (label < 255)).any())
        if ((label > 0) & (label < 255)).any():
            assert not np.array_equal(stored, plan.label(label > 0))  # the tools are not edges
        frame = cv2.cvtColor(cv2.imread(str(folder / "imgs" / "frame_0000.png")), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(clip.read("rgb", 0), plan.rgb(frame))
        # The labelled instrument is masked where it stays (tool in every frame here), and is
        # not an overlay: Seq_015_42000's static bright tool was boxed out as one (4.2% of the
        # frame at 288 px, tissue with it) before its labels were used.
        maps = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((folder / "segm_maps").glob("*.png"))]
        tool = np.logical_and.reduce([plan.label((m >= 127) & (m <= 129)) != 0 for m in maps])
        assert tool.any() and not clip.read("valid")[tool].any()
        assert clip.attrs["valid_mask"]["tool_fraction"] > 0.02
        assert clip.attrs["valid_mask"]["overlay_fraction"] < 0.02
    assert tools_seen


def test_real_laparoscopy_video_ingests_with_a_camera_yaml(shared_data, tmp_path):
    video = _need(shared_data / "videos" / "laparoscopy-1280x720.mp4")
    camera = PinholeRadTan(1280, 720, 480.0, 480.0, 639.5, 359.5, k1=-0.12, k2=0.02)  # about the target's view
    yaml_path = save_camera_yaml(camera, tmp_path / "camera.yaml")
    out = tmp_path / "s.zarr"
    result = ingest("videos", "--root", video, "--out", out, "--camera", yaml_path, "--size", 64, "--workers", 1)
    assert result.exit_code == 0, result.stderr
    clip = Store(out).clip("videos-laparoscopy-1280x720")
    assert clip.n_frames == probe_video(video).n_frames == 250  # every frame, none twice
    np.testing.assert_array_equal(clip.read("frame_index"), np.arange(250))
    assert clip.attrs["fps"] == 25.0 and clip.attrs["crop"] == [280, 0, 720, 720]
    assert clip.attrs["camera"] == camera.to_dict()
    # `videos` take the source's own focal length by default (`--target source`), centred.
    np.testing.assert_allclose(clip.K, [[480 * 64 / 720, 0, 31.5], [0, 480 * 64 / 720, 31.5], [0, 0, 1]])
    valid = clip.read("valid")
    # This video's round field is wider than the frame is tall: the centre square is almost all scene.
    assert valid.mean() > 0.85 and valid[16:48, 16:48].all()
    assert clip.read("rgb", 125)[valid != 0].mean() > 40


def _scopeguide_video(frame_bgr: np.ndarray, path, n: int = 24) -> np.ndarray:
    """A video whose scene moves while the inset (x 36-246, y 384-551), the text, the icon and the
    black border stay put; returns the inset's mask in source pixels."""
    h, w = frame_bgr.shape[:2]
    rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
    lit = (rgb.max(axis=2) > 20).astype(np.uint8)
    n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(lit)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    field = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(field, cv2.convexHull(cv2.findNonZero((labels == best).astype(np.uint8))), 1)
    field = cv2.erode(field, np.ones((9, 9), np.uint8)).astype(bool)
    static = np.zeros((h, w), bool)
    static[384:552, 36:247] = True  # the ScopeGuide inset
    static[430:485, 620:675] = True  # the icon at the right
    with VideoWriter(path, w, h, 25) as video:
        for i in range(n):
            angle = 2 * np.pi * i / n
            m = cv2.getRotationMatrix2D((w / 2, h / 2), 4 * np.sin(angle), 1.0 + 0.04 * np.sin(2 * angle))
            m[:, 2] += (12 * np.cos(angle), 9 * np.sin(angle))
            moved = cv2.warpAffine(rgb, m, (w, h), borderMode=cv2.BORDER_REFLECT)
            out = rgb.copy()
            scene = field & ~static
            out[scene] = moved[scene]
            video.write(out)
    inset = np.zeros((h, w), np.uint8)
    inset[384:552, 36:247] = 1
    return inset


def test_valid_mask_of_a_real_scopeguide_frame_excludes_the_inset_and_keeps_the_scene(shared_data, tmp_path):
    frame = cv2.imread(str(_need(shared_data / "hyperkvasir" / "frame-720x576-scopeguide.jpg")))
    folder = tmp_path / "hk" / "labeled-videos" / "lower-gi-tract" / "quality-of-mucosal-view" / "BBPS-2-3"
    folder.mkdir(parents=True)
    inset = _scopeguide_video(frame, folder / "scopeguide.avi")
    out = tmp_path / "s.zarr"
    size = 144
    result = ingest("hyperkvasir", "--root", tmp_path / "hk", "--out", out, "--size", size, "--workers", 1)
    assert result.exit_code == 0, result.stderr
    clip = Store(out).clip("hyperkvasir-scopeguide")
    valid = clip.read("valid").astype(bool)
    assert clip.attrs["valid_mask"]["overlays"] == "detected"
    # Where the inset lands in the stored image: its mask through the same crop and undistortion.
    plan = plan_frames(720, 576, center_square_crop(720, 576), size, default_camera(720, 576),
                       paper_target_pinhole(size))
    inset_out = plan.label(inset).astype(bool)
    assert inset_out.sum() > 0.05 * size * size
    assert valid[inset_out].mean() < 0.02
    # The scene: inside the field, away from the inset, the icon and the border.
    field = plan.label(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) > 20).astype(bool)
    field = cv2.erode(field.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    icon = np.zeros((576, 720), np.uint8)
    icon[430:485, 620:675] = 1
    away = cv2.dilate((inset_out | plan.label(icon).astype(bool)).astype(np.uint8), np.ones((7, 7), np.uint8))
    scene = field & (away == 0) & plan.geometric_valid.astype(bool)
    assert scene.sum() > 0.3 * size * size
    assert valid[scene].mean() > 0.97


def _moving_inside(image_rgb: np.ndarray, field: np.ndarray, n: int, path_or_none=None):
    """`n` frames of `image_rgb` moved a little (rotation, zoom, shift) inside the fixed `field`
    (H, W bool), black outside it: a scope moving while its field of view stays put."""
    h, w = field.shape
    for i in range(n):
        angle = 2 * np.pi * i / n
        m = cv2.getRotationMatrix2D((w / 2, h / 2), 3 * np.sin(angle), 1.0 + 0.03 * np.sin(2 * angle))
        m[:, 2] += (10 * np.cos(angle), 7 * np.sin(angle))
        moved = cv2.warpAffine(image_rgb, m, (w, h), borderMode=cv2.BORDER_REFLECT)
        yield np.where(field[..., None], moved, 0).astype(np.uint8)


def test_real_side_by_side_video_stores_its_rgb_half_with_region_left(shared_data, tmp_path):
    """The published colonoscopy RGB|depth video (384x192: RGB left, depth right): the centre
    crop straddles both halves; `--region left` stores the RGB half alone."""
    video = _need(shared_data / "videos" / "colonoscopy-rgb-and-depth-side-by-side.mp4")
    out = tmp_path / "s.zarr"
    result = ingest("videos", "--root", video, "--out", out, "--size", 48, "--workers", 1, "--camera", "none",
                    "--max-frames", 4, "--region", "left")
    assert result.exit_code == 0, result.stderr
    clip = Store(out).clip("videos-colonoscopy-rgb-and-depth-side-by-side")
    assert clip.attrs["crop"] == [0, 0, 192, 192] and clip.attrs["options"]["region"] == "left"


def test_real_h264_video_with_b_frames_stores_every_frame_once_in_order(shared_data, tmp_path):
    """A real H.264 file with B-frames (presentation order differs from decode order), decoded
    with frame threads: every frame is stored once, in order, and at --target-fps 3 every other."""
    video = _need(shared_data / "videos" / "colonoscopy-rgb-and-depth-side-by-side.mp4")
    full, half = tmp_path / "full.zarr", tmp_path / "half.zarr"
    for out, extra in ((full, ()), (half, ("--target-fps", 3))):
        result = ingest("videos", "--root", video, "--out", out, "--size", 48, "--workers", 1, "--camera", "none", *extra)
        assert result.exit_code == 0, result.stderr
    clip_id = "videos-colonoscopy-rgb-and-depth-side-by-side"
    clip, sub = Store(full).clip(clip_id), Store(half).clip(clip_id)
    assert clip.n_frames == 600 and clip.attrs["fps"] == 6.0 and clip.attrs["crop"] == [96, 0, 192, 192]
    np.testing.assert_array_equal(clip.read("frame_index"), np.arange(600))
    # An independent decode: one thread, no timestamps, frames counted as they come out, each
    # resampled by the same plan (BT.709 4:2:0: from its planes, `FramePlan.rgb_from_yuv`).
    from prism.core.decode import Yuv420
    from prism.core.frames import Crop, plan_frames

    plan = plan_frames(384, 192, Crop(96, 0, 192, 192), 48)
    with av.open(str(video)) as container:
        decoded = [plan.rgb_from_yuv(Yuv420.of(f)) for f in container.decode(video=0)]
    assert len(decoded) == 600
    for k in (0, 1, 2, 3, 299, 598, 599):
        np.testing.assert_array_equal(clip.read("rgb", k), decoded[k])
    assert sub.n_frames == 300 and sub.attrs["fps"] == 3.0 and sub.attrs["source_fps"] == 6.0
    np.testing.assert_array_equal(sub.read("frame_index"), np.arange(0, 600, 2))
    np.testing.assert_array_equal(sub.read("rgb"), clip.read("rgb")[::2])


def test_valid_mask_follows_the_real_endomapper_field_through_its_real_calibration(shared_data, tmp_path):
    """Frames inside EndoMapper's real 720x540 field mask, undistorted with the real
    Kannala-Brandt calibration of that scope: the stored valid mask is the field carried
    through the same crop and undistortion."""
    from prism.core.cameras import load_opencv_fisheye_yaml

    border = cv2.imread(str(_need(shared_data / "endomapper" / "endoscopy_borders.png")), cv2.IMREAD_GRAYSCALE) > 0
    camera = load_opencv_fisheye_yaml(_need(shared_data / "endomapper" / "kannala-brandt-settings.yaml"),
                                      width=720, height=540)
    rng = np.random.default_rng(5)
    scene = cv2.GaussianBlur(rng.integers(40, 256, (540, 720, 3), dtype=np.uint8), (0, 0), 4)
    video = tmp_path / "endomapper_field.avi"
    with VideoWriter(video, 720, 540, 25) as writer:
        for frame in _moving_inside(scene, border, 16):
            writer.write(frame)
    out, size = tmp_path / "s.zarr", 96
    result = ingest("videos", "--root", video, "--out", out, "--size", size, "--workers", 1,
                    "--camera", save_camera_yaml(camera, tmp_path / "kb.yaml"))
    assert result.exit_code == 0, result.stderr
    clip = Store(out).clip("videos-endomapper_field")
    valid = clip.read("valid").astype(bool)
    plan = plan_frames(720, 540, center_square_crop(720, 540), size, camera, paper_target_pinhole(size))
    field = plan.label(border).astype(bool) & plan.geometric_valid.astype(bool)  # any overlap counts
    inner = cv2.erode(plan.label(~border).astype(np.uint8) ^ 1, np.ones((5, 5), np.uint8)).astype(bool)
    inner &= cv2.erode(plan.geometric_valid, np.ones((5, 5), np.uint8)).astype(bool)
    assert inner.sum() > 0.5 * size * size
    assert valid[~field].sum() == 0  # nothing outside the real field is valid
    assert valid[inner].mean() > 0.99  # and all of it, away from the edge, is


@pytest.mark.parametrize("size", [96, 128])
def test_real_c3vd_frame_ingests_with_the_real_calibration_poses_and_field_mask(shared_data, tmp_path, size):
    """A C3VD sequence made of the real colour frame (moved inside the official field-of-view
    mask), the real occlusion mask, the first poses of the real pose.txt and depth codes that are
    valid inside the field only; the real calibration file beside it. The frame's pale fold under
    the light is static only in thin strips while this scope moves slowly: it must stay scene,
    not be boxed out as burnt-in text, at any size (it was at 128 px in either stretch order)."""
    color = cv2.imread(str(_need(shared_data / "c3vd" / "frame" / "0000_color.png")))
    occlusion = cv2.imread(str(_need(shared_data / "c3vd" / "frame" / "0000_occlusion.png")), cv2.IMREAD_GRAYSCALE)
    fov = cv2.imread(str(_need(shared_data / "c3vd" / "calibration" / "mask.png")), cv2.IMREAD_GRAYSCALE) > 0
    calibration = _need(shared_data / "c3vd" / "calibration" / "cfhq190l_omnidirectional_values.txt")
    pose_lines = _need(shared_data / "c3vd" / "cecum_t1_a" / "pose.txt").read_text().splitlines()[:10]
    root = tmp_path / "c3vd"
    (root / "calibration").mkdir(parents=True)
    (root / "calibration" / calibration.name).write_bytes(calibration.read_bytes())
    seq = root / "cecum_t1_a"
    seq.mkdir()
    depth_code = np.where(fov, 3000, 0).astype(np.uint16)  # 3000 / 65535 * 100 mm inside the field
    rgb = cv2.cvtColor(color, cv2.COLOR_BGR2RGB)
    for k, frame in enumerate(_moving_inside(rgb, fov, 10)):
        assert cv2.imwrite(str(seq / f"{k:04d}_color.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        assert cv2.imwrite(str(seq / f"{k:04d}_depth.tiff"), depth_code)
        assert cv2.imwrite(str(seq / f"{k:04d}_occlusion.png"), occlusion)
    (seq / "pose.txt").write_text("\n".join(pose_lines) + "\n")
    out = tmp_path / "s.zarr"
    result = ingest("c3vd", "--root", root, "--out", out, "--size", size, "--workers", 1)
    assert result.exit_code == 0, result.stderr
    clip = Store(out).clip("c3vd-cecum_t1_a")
    assert clip.n_frames == 10 and clip.attrs["split"] == "train"
    camera = load_c3vd_calibration(calibration)
    assert clip.attrs["camera"] == camera.to_dict()
    np.testing.assert_allclose(clip.read("pose"), read_poses(seq / "pose.txt"))
    plan = plan_frames(1350, 1080, center_square_crop(1350, 1080), size, camera, paper_target_pinhole(size))
    np.testing.assert_array_equal(clip.read("occlusion", 3), plan.label(occlusion))
    np.testing.assert_array_equal(clip.read("rgb", 4), plan.rgb(cv2.imread(str(seq / "0004_color.png"))[..., ::-1]))
    # Depth: nearest samples of the codes, so exactly the one valid value or 0, never a blend.
    depth = clip.read("depth", 0)
    assert set(np.unique(depth)) <= {0.0, np.float32(3000 / 65535 * 100)}
    field = plan.label(fov).astype(bool) & plan.geometric_valid.astype(bool)
    np.testing.assert_array_equal(depth > 0, plan.depth(fov.astype(np.float32)) > 0)
    valid = clip.read("valid").astype(bool)
    assert valid[~field].sum() == 0  # the official field of view bounds the valid mask
    inner = cv2.erode((plan.label(~fov) == 0).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    inner &= cv2.erode(plan.geometric_valid, np.ones((5, 5), np.uint8)).astype(bool)
    assert inner.sum() > 0.5 * size * size and valid[inner].mean() > 0.99
