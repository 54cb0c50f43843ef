"""`ingest --target` and `--region` (issue 19, section 3): any video framed right.

- `--target source|paper|FILE.yaml`: the stored pinhole. The paper's wide target asks a
  narrower camera for rays outside its image (a 1280x720 video at fx 1000 keeps ~21% of the
  stored frame); the source's own focal length keeps all of it. `videos` defaults to source,
  the paper's datasets to paper (their bytes pinned in test_ingest_content.py).
- `--region left|right|x,y,w,h`: the part of a video frame that is the image (a side-by-side
  RGB|depth video), cut before the usual crop and recorded in the clip's options.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import prism.cli.data  # noqa: F401  (registers the commands)
from prism.datasets.synthetic.writers.video import VideoWriter
from prism.core.cameras import PinholeRadTan, save_camera_yaml
from prism.datasets.hyperkvasir import paper_target_pinhole
from prism.cli.app import app
from prism.core.frames import center_square_crop, plan_frames
from prism.pipeline.ingest import IngestOptions, default_target, target_camera
from prism.pipeline.store import Store
from tests.cli_errors import assert_one_error_line, assert_only_error_line

runner = CliRunner()
SIZE = 32
#: A plausible laparoscope: 1280x720, fx 1000, a little barrel distortion.
LAPAROSCOPE = PinholeRadTan(1280, 720, 1000.0, 1000.0, 639.5, 359.5, k1=-0.08)
#: The same camera for the test videos' 128x72 frames.
SMALL = LAPAROSCOPE.scaled(0.1, 0.1)


def ingest(*args):
    return runner.invoke(app, ["ingest", *map(str, args), "--size", SIZE, "--workers", 1])


def _share(camera, target_name: str, size: int = 288) -> float:
    crop = center_square_crop(camera.width, camera.height)
    target = target_camera(IngestOptions(size=size, target=target_name), camera, crop)
    plan = plan_frames(camera.width, camera.height, crop, size, camera, target)
    return float(plan.geometric_valid.mean())


def test_the_source_target_keeps_a_narrow_cameras_frame_that_the_papers_leaves_mostly_black():
    assert 0.20 < _share(LAPAROSCOPE, "paper") < 0.23
    assert _share(LAPAROSCOPE, "source") > 0.90


def test_the_source_target_is_the_cameras_focal_length_on_the_stored_crop_centred():
    crop = center_square_crop(1280, 720)
    target = target_camera(IngestOptions(size=288, target="source"), LAPAROSCOPE, crop)
    np.testing.assert_allclose(target.K, [[400.0, 0, 143.5], [0, 400.0, 143.5], [0, 0, 1]])  # 1000 * 288/720


def test_the_paper_datasets_keep_the_paper_target_and_videos_take_the_source():
    assert [default_target(d) for d in ("hyperkvasir", "c3vd", "endomapper", "segcol")] == ["paper"] * 4
    assert default_target("videos") == "source"


def _textured(h: int, w: int, seed: int) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(60, 255, (h, w, 3), dtype=np.uint8), (0, 0), 2)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """One 128x72 video of a bright texture, 4 frames."""
    root = tmp_path_factory.mktemp("videos")
    base = _textured(72, 160, 1)
    with VideoWriter(root / "lap.avi", 128, 72, 25) as video:
        for k in range(4):
            video.write(np.ascontiguousarray(base[:, 4 * k:4 * k + 128]))
    return root


@pytest.fixture(scope="module")
def camera_yaml(tmp_path_factory) -> Path:
    return save_camera_yaml(SMALL, tmp_path_factory.mktemp("cam") / "lap.yaml")


def test_videos_store_the_source_target_by_default_and_the_paper_when_asked(folder, camera_yaml, tmp_path):
    shares = {}
    for name, extra in (("default", ()), ("paper", ("--target", "paper"))):
        out = tmp_path / f"{name}.zarr"
        result = ingest("videos", "--root", folder, "--out", out, "--camera", camera_yaml, *extra)
        assert result.exit_code == 0, result.stderr
        clip = Store(out).clip("videos-lap")
        shares[name] = float(clip.read("valid").mean())
        assert clip.attrs["options"]["target"] == ("source" if name == "default" else "paper")
    assert shares["default"] > 0.90 and shares["paper"] < 0.30
    # Another target is another content: the clip is stale, not skipped.
    rerun = ingest("videos", "--root", folder, "--out", tmp_path / "paper.zarr", "--camera", camera_yaml)
    assert rerun.exit_code == 1 and "target: 'paper' -> 'source'" in rerun.stderr


def test_a_target_yaml_is_scaled_to_the_stored_size(folder, camera_yaml, tmp_path):
    normalised = save_camera_yaml(PinholeRadTan(1, 1, 0.8, 0.8, 0.5, 0.5), tmp_path / "target.yaml")
    out = tmp_path / "s.zarr"
    result = ingest("videos", "--root", folder, "--out", out, "--camera", camera_yaml, "--target", normalised)
    assert result.exit_code == 0, result.stderr
    clip = Store(out).clip("videos-lap")
    np.testing.assert_allclose(clip.K, [[0.8 * SIZE, 0, 0.5 * SIZE], [0, 0.8 * SIZE, 0.5 * SIZE], [0, 0, 1]])
    assert clip.attrs["options"]["target"]["fx"] == 0.8


def test_a_target_yaml_with_distortion_or_of_another_model_is_refused_in_one_line(folder, camera_yaml, tmp_path):
    out = tmp_path / "s.zarr"
    distorted = save_camera_yaml(paper_target_pinhole(SIZE).scaled(1, 1), tmp_path / "d.yaml")
    distorted.write_text(distorted.read_text().replace("k1: 0.0", "k1: -0.08"))
    result = ingest("videos", "--root", folder, "--out", out, "--camera", camera_yaml, "--target", distorted)
    assert_only_error_line(result, f"--target {distorted}", "must be distortion-free", "k1 -0.08")
    wide = save_camera_yaml(PinholeRadTan(64, 48, 40.0, 40.0, 31.5, 23.5), tmp_path / "wide.yaml")
    result = ingest("videos", "--root", folder, "--out", out, "--camera", camera_yaml, "--target", wide)
    assert_only_error_line(result, "expected width == height", "64x48")
    result = ingest("videos", "--root", folder, "--out", out, "--camera", camera_yaml, "--target", "widest")
    assert_only_error_line(result, "--target", "paper, source or a camera YAML", "'widest'")
    assert not out.exists()


# ------------------------------------------------------------------------------ --region
W, H = 96, 80  # each half of the side-by-side video


@pytest.fixture(scope="module")
def side_by_side(tmp_path_factory) -> Path:
    """A side-by-side video: a reddish texture (RGB) left, a grey ramp (depth) right."""
    root = tmp_path_factory.mktemp("sbs")
    rgb = _textured(H, W + 12, 2)
    rgb[..., 1:] //= 3
    ramp = np.repeat(np.linspace(40, 220, W, dtype=np.uint8)[None, :, None], 3, axis=2)
    with VideoWriter(root / "sbs.avi", 2 * W, H, 25) as video:
        for k in range(3):
            frame = np.concatenate([rgb[:, 4 * k:4 * k + W], np.repeat(ramp, H, axis=0)], axis=1)
            video.write(np.ascontiguousarray(frame))
    return root


def _region(side_by_side, tmp_path, name, *extra):
    out = tmp_path / f"{name}.zarr"
    result = ingest("videos", "--root", side_by_side, "--out", out, *(("--camera", "none") if "--camera" not in extra else ()), *extra)
    return result, out


def test_a_region_cuts_one_half_of_a_side_by_side_video_before_the_crop(side_by_side, tmp_path):
    stored = {}
    for name, extra in (("whole", ()), ("left", ("--region", "left")), ("right", ("--region", "right")),
                        ("xywh", ("--region", f"{W},0,{W},{H}"))):
        result, out = _region(side_by_side, tmp_path, name, *extra)
        assert result.exit_code == 0, result.stderr
        clip = Store(out).clip("videos-sbs")
        stored[name] = (clip.attrs, clip.read("rgb").astype(np.int16))
    side = H
    assert stored["whole"][0]["crop"] == [W - side // 2, 0, side, side]  # straddles both halves
    assert stored["left"][0]["crop"] == [(W - side) // 2, 0, side, side]
    assert stored["right"][0]["crop"] == [W + (W - side) // 2, 0, side, side]
    assert stored["left"][0]["options"]["region"] == "left"
    assert stored["xywh"][0]["options"]["region"] == [W, 0, W, H]
    assert "region" not in stored["whole"][0]["options"]  # as before the option existed
    left, right = stored["left"][1], stored["right"][1]
    assert (left[..., 0] - left[..., 1]).mean() > 60  # reddish texture only
    assert np.abs(right[..., 0] - right[..., 1]).max() < 12  # grey ramp only
    np.testing.assert_array_equal(stored["xywh"][1], right)


def test_a_region_outside_the_frame_fails_naming_the_option_and_the_frame_size(side_by_side, tmp_path):
    result, out = _region(side_by_side, tmp_path, "out", "--region", f"{W + 8},0,{W},{H}")
    line = assert_one_error_line(result, ("--region", f"{W + 8},0,{W},{H}", f"outside the {2 * W}x{H} frame"))
    assert result.exit_code == 1 and result.stderr.count("outside the") == 1, line
    assert Store(out).all_clip_ids() == []


@pytest.mark.parametrize("value, expect", [("1,2,3", "'1,2,3'"), ("top", "'top'"), ("0,0,0,10", "[0, 0, 0, 10]")])
def test_a_malformed_region_is_refused_in_one_line(side_by_side, tmp_path, value, expect):
    result, out = _region(side_by_side, tmp_path, "bad", "--region", value)
    assert_only_error_line(result, "--region", "expected left, right or x,y,w,h", expect)
    assert not out.exists()


def test_a_region_is_refused_for_the_papers_datasets(tmp_path):
    result = ingest("hyperkvasir", "--root", tmp_path, "--out", tmp_path / "s.zarr", "--region", "left")
    assert_only_error_line(result, "--region", "is for `videos`")


def test_crop_auto_looks_for_the_field_inside_the_region_only(side_by_side, tmp_path):
    result, out = _region(side_by_side, tmp_path, "auto", "--region", "right", "--crop", "auto")
    assert result.exit_code == 0, result.stderr
    x0, y0, w, h = Store(out).clip("videos-sbs").attrs["crop"]
    assert x0 >= W and x0 + w <= 2 * W and (w, h) == (H, H)  # inside the right half


def test_a_rerun_of_a_region_with_its_camera_is_skipped_not_stale(side_by_side, tmp_path):
    """The camera describes the region: the rerun's camera check must read it at the region's
    size (here of the frame's aspect ratio, where the full frame's size would rescale it)."""
    camera = save_camera_yaml(PinholeRadTan(W, H // 2, 60.0, 60.0, W / 2 - 0.5, H / 4 - 0.5, k1=-0.05),
                              tmp_path / "half.yaml")
    args = ("--region", f"0,0,{W},{H // 2}", "--camera", camera)
    first, out = _region(side_by_side, tmp_path, "rerun", *args)
    assert first.exit_code == 0, first.stderr
    second = ingest("videos", "--root", side_by_side, "--out", out, *args)
    assert second.exit_code == 0, second.stderr
    assert "0 ingested (0 frames), 1 skipped" in second.stdout
