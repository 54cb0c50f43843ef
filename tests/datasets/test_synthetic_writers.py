"""The synthetic writers put clips on disk exactly in each real dataset's layout.

Most tests feed the writers frames built from seeded random arrays (fast, and the expected
file contents are known exactly); the tests marked "renderer" write real rendered clips and
check them against the renderer's own frames, re-rendered from the same seed.
"""

from __future__ import annotations

import csv
import gc
import hashlib
import json
import re
import uuid
import weakref
import xml.etree.ElementTree as ET
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from prism.datasets.synthetic import RenderedFrame
from prism.datasets.synthetic.writers import (
    LAYOUTS,
    layout_spec,
    parse_size,
    plan_clips,
    render_clip,
    write_dataset,
)
from prism.datasets.synthetic.writers import c3vd, endomapper, hyperkvasir, segcol
from prism.datasets.synthetic.writers.overlays import SCOPEGUIDE_RGB, draw_overlay
from prism.datasets.synthetic.writers.polylines import draw_polylines, mask_to_polylines
from prism.core.cameras import KannalaBrandt, load_endomapper_xml
from prism.datasets.hyperkvasir import hyperkvasir_default_camera
from prism.core.errors import InputError, PrismError, ShapeError

SMALL = (96, 80)
DEPTH_QUANTUM_MM = 100 / 65535


# ----------------------------------------------------------------------------- helpers
def fake_frames(request):
    """Frames of the request's size from seeded random arrays (smooth image, noisy depth)."""
    w, h = request.size
    rng = np.random.default_rng(request.seed)
    # Tissue-like: fine detail in brightness, colour varying slowly (as in endoscopy images).
    grey = cv2.GaussianBlur(rng.random((h + 40, w + 40)).astype(np.float32), (0, 0), 2.5)
    grey = cv2.normalize(grey, None, 0.25, 1.0, cv2.NORM_MINMAX)
    tint = cv2.GaussianBlur(rng.random((h + 40, w + 40, 3)).astype(np.float32), (0, 0), 12)
    tint = cv2.normalize(tint, None, 0.0, 0.3, cv2.NORM_MINMAX)
    base = np.clip(255 * grey[..., None] * (np.array([0.95, 0.5, 0.42]) + tint), 0, 255).astype(np.uint8)
    for i in range(request.n_frames):
        r = np.random.default_rng([request.seed, i])
        rgb = np.ascontiguousarray(base[i % 20:i % 20 + h, (3 * i) % 20:(3 * i) % 20 + w])
        depth = r.uniform(1.0, 130.0, (h, w)).astype(np.float32)
        valid = (r.random((h, w)) > 0.1).astype(np.uint8)
        depth[valid == 0] = 0
        edges = np.zeros((h, w), np.uint8)
        cv2.ellipse(edges, (w // 2, h // 2), (w // 3, h // 4), 0, 15 * i, 15 * i + 240, 1, 1)
        cv2.line(edges, (3, h - 4), (w // 3, h // 2 + i % 5), 1, 1)
        angle = 0.05 * i
        pose = np.eye(4)
        pose[:3, :3] = cv2.Rodrigues(np.array([0.1, angle, 0.3 * angle]))[0]
        pose[:3, 3] = [0.1 * i + 1 / 3, -2.0, 0.5 * i]
        zero, zero3 = np.zeros((h, w), np.float32), np.zeros((h, w, 3), np.float32)
        yield RenderedFrame(rgb=rgb, depth=depth, pose=pose, valid=valid,
                            occlusion=np.where(valid == 0, 255, 0).astype(np.uint8), fold_edges=edges,
                            shading=zero, albedo=zero3, specular=zero, normals=zero3,
                            field=np.ones((h, w), np.uint8))


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    diff = (a.astype(np.float64) - b.astype(np.float64)) ** 2
    if mask is not None:
        diff = diff[mask]
    return float(10 * np.log10(255.0**2 / max(diff.mean(), 1e-12)))


def away_from(mask: np.ndarray, margin: int = 4) -> np.ndarray:
    """Pixels more than `margin` px from a mask (the scene, clear of overlay borders)."""
    kernel = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), kernel) == 0


def decode(path: Path) -> tuple[list[np.ndarray], av.video.stream.VideoStream]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return frames, (stream.codec_context.name, stream.average_rate)


def tree_digest(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def write_fake(layout: str, out: Path, clips: int = 2, frames: int = 4, size=SMALL, seed: int = 7, **kw):
    return write_dataset(layout, out, clips, frames, size, None, seed, source=fake_frames, **kw)


# ----------------------------------------------------------------------------- dispatcher
def test_layouts_are_the_four_real_datasets():
    assert LAYOUTS == ("hyperkvasir", "c3vd", "segcol", "endomapper")
    assert layout_spec("hyperkvasir").fps == 25 and layout_spec("endomapper").fps == 50
    assert abs(layout_spec("c3vd").fps - 29.97) < 1e-3
    assert layout_spec("hyperkvasir").default_size == (720, 576)
    assert layout_spec("c3vd").default_size == (675, 540)
    assert layout_spec("segcol").default_size == (640, 480)
    assert layout_spec("endomapper").default_size == (720, 540)


@pytest.mark.parametrize("text, expected", [("320x256", (320, 256)), ("96X80", (96, 80))])
def test_parse_size_reads_width_by_height(text, expected):
    assert parse_size(text) == expected


@pytest.mark.parametrize("text", ["320", "320x", "x256", "12y3", "-3x4", "3.5x4", "1x2x3"])
def test_parse_size_rejects_malformed_sizes(text):
    with pytest.raises(InputError, match="--size"):
        parse_size(text)


@pytest.mark.parametrize("kwargs, option", [
    ({"clips": 0}, "--clips"), ({"frames": 0}, "--frames"), ({"size": (97, 80)}, "--size"),
    ({"size": (8, 8)}, "--size"), ({"speed": 0.0}, "--speed"), ({"speed": float("nan")}, "--speed"),
    ({"seed": -1}, "--seed"),
])
def test_write_dataset_rejects_bad_options_before_writing(tmp_path, kwargs, option):
    args = {"clips": 1, "frames": 2, "size": SMALL, "speed": None, "seed": 0} | kwargs
    with pytest.raises(InputError, match=re.escape(option)):
        write_dataset("hyperkvasir", tmp_path / "out", args["clips"], args["frames"], args["size"], args["speed"],
                      args["seed"], source=fake_frames)
    assert not (tmp_path / "out").exists()


def test_unknown_layout_names_the_choices(tmp_path):
    with pytest.raises(InputError, match="hyperkvasir, c3vd, segcol, endomapper"):
        write_dataset("kitti", tmp_path, 1, 1, source=fake_frames)


def test_output_that_is_a_file_is_an_input_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        with pytest.raises(InputError, match=re.escape(str(out))):
            write_fake("c3vd", out)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_existing_clips_are_never_overwritten(tmp_path, layout):
    write_fake(layout, tmp_path, clips=1, frames=2)
    before = tree_digest(tmp_path)
    with pytest.raises(InputError, match="already exists"):
        write_fake(layout, tmp_path, clips=2, frames=3)
    assert tree_digest(tmp_path) == before
    if layout == "segcol":  # clips of another seed have other names: they go beside the first
        write_fake(layout, tmp_path, clips=1, frames=2, seed=99)
        assert len(list(tmp_path.glob("train/Seq_*"))) == 2
    if layout == "hyperkvasir":  # ... but there is one label file, which is not overwritten either
        with pytest.raises(InputError, match="video-labels.csv"):
            write_fake(layout, tmp_path, clips=1, frames=2, seed=99)


def test_source_giving_the_wrong_size_is_a_shape_error(tmp_path):
    def wrong(request):
        for frame in fake_frames(request):
            yield RenderedFrame(**{**frame.__dict__, "rgb": frame.rgb[:-1]})

    with pytest.raises(ShapeError, match="rgb"):
        write_dataset("c3vd", tmp_path, 1, 2, SMALL, source=wrong)


def test_source_giving_too_few_frames_is_an_error(tmp_path):
    def short(request):
        yield from list(fake_frames(request))[:-1]

    with pytest.raises(PrismError, match="gave 2 frames, 3 were asked for"):
        write_dataset("segcol", tmp_path, 1, 3, SMALL, source=short)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_run_stopped_partway_leaves_out_as_it_was_and_the_rerun_writes_it_all(tmp_path, layout):
    # Ctrl-C during the second clip: nothing of the run is left in OUT (not the first clip,
    # whose path a rerun would refuse, nor half the second), and the same command then writes
    # exactly what an uninterrupted run writes.
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("the user's own file")

    def interrupted(request):
        for i, frame in enumerate(fake_frames(request)):
            if request.index == 1 and i == 2:
                raise KeyboardInterrupt
            yield frame

    with pytest.raises(KeyboardInterrupt):
        write_dataset(layout, out, 2, 4, SMALL, None, 7, source=interrupted)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]

    write_fake(layout, out)
    write_fake(layout, tmp_path / "straight")
    assert tree_digest(out) == {"keep.txt": tree_digest(out)["keep.txt"], **tree_digest(tmp_path / "straight")}


def test_a_file_outside_the_layouts_targets_is_reported(tmp_path, monkeypatch):
    # The staging folder is moved target by target: a writer writing elsewhere would lose files.
    monkeypatch.setattr(c3vd, "targets", lambda planned: [])
    with pytest.raises(PrismError, match=r"synth wrote files its layout does not list: \['cecum_t1_a/0000_color.png'"):
        write_fake("c3vd", tmp_path, clips=1, frames=1)


def test_progress_is_told_every_frame(tmp_path, capsys):
    counts = []
    summary = write_fake("segcol", tmp_path / "a", clips=2, frames=3, progress=counts.append)
    assert counts == [1] * 6 and summary.frames == 6
    write_fake("segcol", tmp_path / "b", clips=1, frames=2, progress=True)  # a bar of its own, on stderr
    assert "synth segcol" in capsys.readouterr().err


@pytest.mark.parametrize("layout", LAYOUTS)
def test_writers_stream_one_frame_at_a_time(tmp_path, layout):
    refs = []
    peak = []

    def tracked(request):
        for frame in fake_frames(request):
            gc.collect()
            peak.append(sum(r() is not None for r in refs))
            refs.append(weakref.ref(frame.rgb))
            yield frame

    write_dataset(layout, tmp_path, 1, 6, SMALL, source=tracked)
    # When a frame is made, at most the previous one is still referenced: memory is flat.
    assert len(peak) == 6 and max(peak) <= 1


@pytest.mark.parametrize("layout", LAYOUTS)
def test_same_seed_gives_byte_identical_files(tmp_path, layout):
    a = write_fake(layout, tmp_path / "a", clips=2, frames=3)
    b = write_fake(layout, tmp_path / "b", clips=2, frames=3)
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")
    c = write_fake(layout, tmp_path / "c", clips=2, frames=3, seed=8)
    assert [x.name for x in a.clips] == [x.name for x in b.clips]
    if layout in ("hyperkvasir", "segcol"):  # names drawn from the seed
        assert {x.name for x in a.clips}.isdisjoint(x.name for x in c.clips)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_more_clips_keep_the_names_of_the_first(layout):
    two = [c.request.name for c in plan_clips(layout, 2, 3, SMALL, None, 5)]
    three = [c.request.name for c in plan_clips(layout, 3, 9, SMALL, None, 5)]
    assert three[:2] == two and len(set(three)) == 3


# ----------------------------------------------------------------------------- Hyper-Kvasir
HK_HEADER = ("Video file,Organ,Finding 1,Classification 1,Detailed description of finding,"
             "Finding 2,Classification 2")


def test_hyperkvasir_writes_the_release_folders_and_label_mix(tmp_path):
    summary = write_fake("hyperkvasir", tmp_path, clips=9, frames=2)
    videos = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.avi"))
    assert len(videos) == 9
    folders = {v.rsplit("/", 1)[0] for v in videos}
    assert folders == {"labeled-videos/lower-gi-tract/quality-of-mucosal-view/BBPS-2-3",
                       "labeled-videos/lower-gi-tract/quality-of-mucosal-view/BBPS-0-1",
                       "labeled-videos/lower-gi-tract/anatomical-landmarks/cecum"}
    names = [Path(v).stem for v in videos]
    for name in names:
        assert uuid.UUID(name).version == 4 and str(uuid.UUID(name)) == name
    with open(tmp_path / "labeled-videos" / "video-labels.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    by_id = {r["Video file"]: r for r in rows}
    # One video has no row: its BBPS category is only in its folder.
    missing = [n for n in names if n not in by_id]
    assert len(missing) == 1
    assert any(v.endswith(f"BBPS-2-3/{missing[0]}.avi") for v in videos)
    bbps_rows = [r for r in rows if "BBPS" in r["Finding 1"] + r["Finding 2"]]
    assert len(bbps_rows) == 8
    details = {r["Detailed description of finding"] for r in bbps_rows}
    assert {"BBPS 0", "BBPS 1", "BBPS 2", "BBPS 3", "", "irregular mucosa"} <= details
    cecum = [r for r in rows if r["Finding 1"] == "cecum"]
    assert len(cecum) == 1 and cecum[0]["Finding 2"] == "BBPS 2-3"
    assert cecum[0]["Classification 2"] == "Quality of mucosal views"
    assert any(v.endswith(f"cecum/{cecum[0]['Video file']}.avi") for v in videos)
    # Non-BBPS findings whose videos this release does not hold.
    others = [r for r in rows if "BBPS" not in r["Finding 1"] + r["Finding 2"]]
    assert {r["Finding 1"] for r in others} >= {"polyps", "ulcer"}
    assert {r["Organ"] for r in rows} == {"Lower GI", "Upper GI"}
    assert len(summary.clips) == 9 and summary.files == ("labeled-videos/video-labels.csv",)


def test_hyperkvasir_label_file_has_the_real_header_and_crlf_line_ends(tmp_path):
    write_fake("hyperkvasir", tmp_path, clips=3, frames=1)
    data = (tmp_path / "labeled-videos" / "video-labels.csv").read_bytes()
    lines = data.split(b"\r\n")
    assert lines[0].decode() == HK_HEADER
    assert b"\n" not in data.replace(b"\r\n", b"") and b"\r" not in data.replace(b"\r\n", b"")
    assert not data.endswith(b"\r\n") and all(lines)  # like the real file: no line end after the last row


def test_hyperkvasir_label_file_looks_like_the_real_one(tmp_path, shared_data):
    real = (shared_data / "hyperkvasir" / "video-labels.csv").read_bytes()
    write_fake("hyperkvasir", tmp_path, clips=9, frames=1)
    ours = (tmp_path / "labeled-videos" / "video-labels.csv").read_bytes()
    assert ours.split(b"\r\n")[0] == real.split(b"\r\n")[0]
    assert real.count(b"\r\n") == real.count(b"\n") and ours.count(b"\r\n") == ours.count(b"\n")
    assert real.endswith(b",") == ours.endswith(b",")
    real_rows = {tuple(r[1:]) for r in csv.reader(real.decode().splitlines())}
    our_rows = [tuple(r[1:]) for r in csv.reader(ours.decode().splitlines())][1:]
    # Every label we write is one the real file holds, word for word.
    assert set(our_rows) <= real_rows, set(our_rows) - real_rows


def test_hyperkvasir_video_decodes_back_above_35_db_at_25_fps(tmp_path):
    planned = plan_clips("hyperkvasir", 2, 6, (160, 128), None, 3)
    write_dataset("hyperkvasir", tmp_path, 2, 6, (160, 128), None, 3, source=fake_frames)
    for clip in planned:
        overlay = draw_overlay(clip.overlay, 160, 128)
        scene = away_from(overlay.mask)
        expected = [overlay.apply(f.rgb) for f in fake_frames(clip.request)]
        decoded, (codec, rate) = decode(tmp_path / clip.video_path)
        assert codec == "mpeg4" and rate == 25
        assert len(decoded) == 6
        assert min(psnr(a, b, scene) for a, b in zip(decoded, expected)) > 35
        # Hard-edged overlays cost 4:2:0 video some dB at their borders, as in the real videos.
        assert min(psnr(a, b) for a, b in zip(decoded, expected)) > 30
        capture = cv2.VideoCapture(str(tmp_path / clip.video_path))
        assert capture.get(cv2.CAP_PROP_FPS) == pytest.approx(25)
        ok, first = capture.read()
        assert ok and psnr(first[..., ::-1], expected[0], scene) > 35
        capture.release()


def test_hyperkvasir_overlays_are_static_text_and_a_teal_inset(tmp_path):
    planned = plan_clips("hyperkvasir", 4, 5, (360, 288), None, 0)
    write_dataset("hyperkvasir", tmp_path, 4, 5, (360, 288), None, 0, source=fake_frames)
    kinds = [(bool(c.overlay.text), bool(c.overlay.inset_corner)) for c in planned]
    assert kinds == [(True, False), (True, True), (False, False), (True, True)]
    clip = planned[1]
    x0, y0, x1, y1 = clip.overlay.inset_box(360, 288)
    assert y1 > 0.9 * 288 and (x0 < 0.1 * 360 or x1 > 0.9 * 360)  # at a lower corner
    decoded, _ = decode(tmp_path / clip.video_path)
    for frame in decoded:
        inset = frame[y0 + 2:y1 - 2, x0 + 2:x1 - 2].reshape(-1, 3).astype(int)
        teal = np.abs(inset - SCOPEGUIDE_RGB).max(axis=1) < 12
        assert teal.mean() > 0.8
    overlay = draw_overlay(clip.overlay, 360, 288)
    text = overlay.mask.copy()
    text[y0:y1, x0:x1] = False
    assert text[: 288 // 3, : 360 // 2].sum() > 50  # text at the top left
    # Static: the same pixels in every decoded frame carry the text.
    values = np.stack([f[text].mean(axis=-1) for f in decoded])
    assert values.mean() > 180 and np.ptp(values, axis=0).mean() < 25


def test_hyperkvasir_camera_is_the_default_camera_on_the_centred_square():
    cam = hyperkvasir.camera((720, 576))
    square = hyperkvasir_default_camera(576)
    crop = cam.cropped(72, 0, 576, 576)
    assert (crop.fx, crop.fy, crop.k1, crop.k2) == (square.fx, square.fy, square.k1, square.k2)
    assert crop.cx == pytest.approx(square.cx, abs=1e-12) and crop.cy == pytest.approx(square.cy, abs=1e-12)
    assert hyperkvasir.camera((576, 720)).cropped(0, 72, 576, 576).cy == pytest.approx(square.cy)


# ----------------------------------------------------------------------------- C3VD
C3VD_NAMES = {f"cecum_t{t}" for t in ("1_a", "1_b", "2_a", "2_b", "2_c", "3_a", "4_a", "4_b")} | {
    "desc_t4_a"} | {f"sigmoid_t{t}" for t in ("1_a", "2_a", "3_a", "3_b")} | {
    f"trans_t{t}" for t in ("1_a", "1_b", "2_a", "2_b", "2_c", "3_a", "3_b", "4_a", "4_b")}


def test_c3vd_sequence_names_are_the_22_real_ones_with_every_split_early():
    assert len(c3vd.SEQUENCES) == 22 and set(c3vd.SEQUENCES) == C3VD_NAMES
    assert [c3vd.split_of(s) for s in c3vd.SEQUENCES[:3]] == ["train", "test", "val"]
    assert sum(c3vd.split_of(s) == "test" for s in c3vd.SEQUENCES) == 4
    with pytest.raises(InputError, match="22"):
        plan_clips("c3vd", 23, 1, SMALL)


def test_c3vd_files_hold_rgb_depth_mm_occlusion_and_column_major_poses(tmp_path):
    write_fake("c3vd", tmp_path, clips=2, frames=4)
    for clip in plan_clips("c3vd", 2, 4, SMALL, None, 7):
        folder = tmp_path / clip.sequence
        names = sorted(p.name for p in folder.iterdir())
        assert names == sorted([f"{i:04d}_{k}" for i in range(4)
                                for k in ("color.png", "depth.tiff", "occlusion.png")] + ["pose.txt"])
        poses = np.loadtxt(folder / "pose.txt", delimiter=",")
        assert poses.shape == (4, 16)
        for i, frame in enumerate(fake_frames(clip.request)):
            color = cv2.imread(str(folder / f"{i:04d}_color.png"), cv2.IMREAD_UNCHANGED)
            assert color.dtype == np.uint8 and np.array_equal(color[..., ::-1], frame.rgb)
            raw = cv2.imread(str(folder / f"{i:04d}_depth.tiff"), cv2.IMREAD_UNCHANGED)
            assert raw.dtype == np.uint16 and raw.shape == SMALL[::-1]
            depth = raw * (100 / 65535)
            inside = (frame.valid == 1) & (frame.depth < 100 - DEPTH_QUANTUM_MM)
            assert np.abs(depth - frame.depth)[inside].max() <= DEPTH_QUANTUM_MM / 2 + 1e-6
            assert (raw[frame.valid == 0] == 0).all()
            assert (raw[(frame.valid == 1) & (frame.depth > 100)] == 65535).all()
            occlusion = cv2.imread(str(folder / f"{i:04d}_occlusion.png"), cv2.IMREAD_UNCHANGED)
            assert occlusion.dtype == np.uint8 and np.array_equal(occlusion, frame.occlusion)
            # Column-major: reshape(4, 4).T gives the camera-to-world matrix, exactly.
            assert np.array_equal(poses[i].reshape(4, 4).T, frame.pose)


def test_c3vd_pose_lines_follow_the_real_file(tmp_path, shared_data):
    lines = (shared_data / "c3vd" / "cecum_t1_a" / "pose.txt").read_text().splitlines()
    real = np.array([[float(v) for v in line.split(",")] for line in lines])
    matrices = real.reshape(-1, 4, 4).transpose(0, 2, 1)
    # Read column-major, the real file gives rigid camera-to-world matrices in mm.
    assert np.allclose(matrices[:, 3], [0, 0, 0, 1])
    rotation = matrices[:, :3, :3]
    assert np.allclose(rotation @ rotation.transpose(0, 2, 1), np.eye(3), atol=1e-4)
    assert np.allclose(np.linalg.det(rotation), 1, atol=1e-4)
    # Our line for the same matrix has the same 16 fields in the same order.
    ours = [float(v) for v in c3vd.pose_line(matrices[0]).split(",")]
    assert ours == list(real[0])
    assert c3vd.pose_line(matrices[0]).count(",") == lines[0].count(",") == 15


def test_c3vd_depth_encoding_matches_the_format():
    depth = np.array([[0.0, 50.0, 99.9999, 100.0, 150.0, 1e-9]], np.float32)
    valid = np.array([[1, 1, 1, 1, 1, 1]], np.uint8)
    code = c3vd.encode_depth(depth, valid)
    assert code.dtype == np.uint16
    assert code.tolist() == [[0, round(50 / 100 * 65535), 65535, 65535, 65535, 0]]
    assert c3vd.encode_depth(depth, np.zeros_like(valid)).max() == 0


def test_c3vd_camera_is_the_official_model_rescaled():
    cam = c3vd.camera((675, 540))
    assert (cam.width, cam.height) == (675, 540)
    assert cam.cx == pytest.approx((678.544839263292 + 0.5) / 2 - 0.5)
    assert cam.poly[0] == pytest.approx(769.243600037458 / 2)


# ----------------------------------------------------------------------------- SegCol
def test_segcol_writes_imgs_maps_and_json_with_unpadded_indices(tmp_path):
    write_fake("segcol", tmp_path, clips=2, frames=12)
    planned = plan_clips("segcol", 2, 12, SMALL, None, 7)
    assert [c.split for c in planned] == ["train", "valid"]
    for clip in planned:
        assert re.fullmatch(r"Seq_\d{3}_\d{5}", clip.name)
        folder = tmp_path / clip.split / clip.name
        assert sorted(p.name for p in (folder / "imgs").iterdir()) == [f"frame_{i:04d}.png" for i in range(12)]
        assert sorted(p.name for p in (folder / "segm_maps").iterdir()) == sorted(
            f"{clip.name}_segm_map_{i}.png" for i in range(12))
        assert sorted(p.name for p in (folder / "json_files").iterdir()) == sorted(
            f"{clip.name}_frame_{i}.json" for i in range(12))
        for i, frame in enumerate(fake_frames(clip.request)):
            img = cv2.imread(str(folder / "imgs" / f"frame_{i:04d}.png"), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(img[..., ::-1], frame.rgb)
            label = cv2.imread(str(folder / "segm_maps" / f"{clip.name}_segm_map_{i}.png"), cv2.IMREAD_UNCHANGED)
            assert label.dtype == np.uint8 and label.ndim == 2
            assert np.array_equal(label, np.where(frame.fold_edges > 0, 255, 0))
            text = (folder / "json_files" / f"{clip.name}_frame_{i}.json").read_text()
            doc = json.loads(text)
            assert doc["metadata"] == {"name": f"{clip.name}/frame_{i}", "width": SMALL[0], "height": SMALL[1]}
            assert list(doc["annotations"]) == [str(i), "colon_folds"] and doc["annotations"][str(i)] == ""
            folds = doc["annotations"]["colon_folds"]
            assert folds and all(re.fullmatch(r"[0-9a-f]{23}", k) for k in folds)
            lines = [np.array(v, dtype=float) for v in folds.values()]
            assert all(line.ndim == 2 and line.shape[1] == 2 and len(line) >= 2 for line in lines)
            # The polylines redraw the label map to within a pixel.
            drawn = draw_polylines(lines, SMALL[1], SMALL[0])
            near = lambda m: cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0  # noqa: E731
            edges = label > 0
            assert (edges & near(drawn)).sum() >= 0.95 * edges.sum()
            assert (drawn.astype(bool) & ~near(edges)).sum() == 0


def test_segcol_json_is_laid_out_like_the_real_files(tmp_path, shared_data):
    real_path = next(iter(sorted((shared_data / "segcol" / "input").glob("*/json_files/*_frame_0.json"))))
    real_text = real_path.read_text()
    write_fake("segcol", tmp_path, clips=1, frames=1)
    ours_text = next(tmp_path.rglob("*_frame_0.json")).read_text()
    real, ours = json.loads(real_text), json.loads(ours_text)
    assert list(ours) == list(real) == ["metadata", "annotations"]
    assert list(ours["metadata"]) == list(real["metadata"])
    assert list(ours["annotations"])[:2] == list(real["annotations"])[:2] == ["0", "colon_folds"]
    real_id, real_line = next(iter(real["annotations"]["colon_folds"].items()))
    our_id, our_line = next(iter(ours["annotations"]["colon_folds"].items()))
    assert len(our_id) == len(real_id) and isinstance(our_line[0][0], float)
    # Same text layout: 4-space indent, no final newline.
    assert ours_text.splitlines()[:3] == ['{', '    "metadata": {', f'        "name": "{ours["metadata"]["name"]}",']
    assert real_text.splitlines()[:2] == ours_text.splitlines()[:2]
    assert real_text.endswith("}") and ours_text.endswith("}")


def test_polylines_trace_every_pixel_of_thin_lines():
    mask = np.zeros((120, 160), np.uint8)
    cv2.ellipse(mask, (80, 60), (50, 30), 0, 20, 300, 1, 1)
    cv2.circle(mask, (130, 95), 15, 1, 1)
    mask[5, 5] = 1  # a speck: left out
    lines = mask_to_polylines(mask)
    assert len(lines) == 2 and all(len(line) < 40 for line in lines)
    drawn = draw_polylines(lines, 120, 160)
    near = cv2.dilate(drawn, np.ones((3, 3), np.uint8)) > 0
    assert (mask.astype(bool) & ~near).sum() == 1  # only the speck


# ----------------------------------------------------------------------------- EndoMapper
def test_endomapper_writes_video_info_and_calibu_calibrations(tmp_path):
    summary = write_fake("endomapper", tmp_path, clips=3, frames=5, size=(128, 96))
    planned = plan_clips("endomapper", 3, 5, (128, 96), None, 7)
    assert [c.sequence for c in planned] == ["Seq_001", "Seq_002", "Seq_003"]
    assert [c.endoscope for c in planned] == [3, 1, 3]
    for clip in planned:
        folder = tmp_path / "Sequences" / clip.sequence
        assert sorted(p.name for p in folder.iterdir()) == sorted([f"{clip.sequence}.mov",
                                                                   f"{clip.sequence}_info.json"])
        info = json.loads((folder / f"{clip.sequence}_info.json").read_text())
        assert info == {"endoscope_number": clip.endoscope, "meta-data": []}
        decoded, (codec, rate) = decode(folder / f"{clip.sequence}.mov")
        assert rate == 50 and len(decoded) == 5
        assert min(psnr(a, f.rgb) for a, f in zip(decoded, fake_frames(clip.request))) > 35
    assert summary.files == ("Calibrations/Endoscope_01/Endoscope_01_geometrical.xml",
                             "Calibrations/Endoscope_03/Endoscope_03_geometrical.xml")
    for number in (1, 3):
        xml = tmp_path / "Calibrations" / f"Endoscope_{number:02d}" / f"Endoscope_{number:02d}_geometrical.xml"
        model = ET.parse(xml).getroot().find("./camera/camera_model")
        assert model.get("type") == "calibu_fu_fv_u0_v0_kb4"
        assert (int(model.findtext("width")), int(model.findtext("height"))) == (128, 96)
        params = [float(v) for v in model.findtext("params").strip().strip("[]").split(";")]
        cam = endomapper.endoscope_camera(number, (128, 96))
        assert params == [cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.k3, cam.k4]
        # The project's calibu loader reads back the camera the clips were rendered with.
        assert load_endomapper_xml(xml) == cam


def test_endomapper_calibration_rescales_the_published_endoscope_03():
    cam = endomapper.endoscope_camera(3, (720, 540))
    assert isinstance(cam, KannalaBrandt)
    assert cam.fx == pytest.approx(726.7941 / 2) and cam.cx == pytest.approx((742.7416 + 0.5) / 2 - 0.5)
    assert (cam.k1, cam.k4) == (-0.1289632, -7.847858e-05)
    assert segcol.camera((640, 480)).fx == pytest.approx(726.7941 * 640 / 1440)


# ----------------------------------------------------------------------------- with the renderer
def test_c3vd_written_from_the_renderer_gives_back_its_frames(tmp_path):
    write_dataset("c3vd", tmp_path, 1, 3, SMALL, None, 11)
    (clip,) = plan_clips("c3vd", 1, 3, SMALL, None, 11)
    folder = tmp_path / clip.sequence
    poses = np.loadtxt(folder / "pose.txt", delimiter=",").reshape(-1, 4, 4).transpose(0, 2, 1)
    for i, frame in enumerate(render_clip(clip.request)):
        color = cv2.imread(str(folder / f"{i:04d}_color.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(color[..., ::-1], frame.rgb)
        depth = cv2.imread(str(folder / f"{i:04d}_depth.tiff"), cv2.IMREAD_UNCHANGED) * (100 / 65535)
        inside = (frame.valid == 1) & (frame.depth < 100 - DEPTH_QUANTUM_MM)
        assert inside.mean() > 0.3
        assert np.abs(depth - frame.depth)[inside].max() <= DEPTH_QUANTUM_MM / 2 + 1e-6
        assert np.array_equal(poses[i], frame.pose)


def test_hyperkvasir_written_from_the_renderer_decodes_above_35_db(tmp_path):
    write_dataset("hyperkvasir", tmp_path, 2, 3, (160, 128), None, 2)
    for clip in plan_clips("hyperkvasir", 2, 3, (160, 128), None, 2):
        overlay = draw_overlay(clip.overlay, 160, 128)
        decoded, _ = decode(tmp_path / clip.video_path)
        rendered = [overlay.apply(f.rgb) for f in render_clip(clip.request)]
        assert len(decoded) == len(rendered) == 3
        assert min(psnr(a, b, away_from(overlay.mask)) for a, b in zip(decoded, rendered)) > 35
