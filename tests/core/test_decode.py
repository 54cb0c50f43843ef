"""PyAV decoding: every frame once, indices from timestamps, truncation and junk are errors."""

from __future__ import annotations

import numpy as np
import pytest

from prism.datasets.synthetic.writers.video import VideoWriter
from prism.core.decode import decode_frames, probe_video
from prism.core.errors import InputError
from prism.pipeline.ingest import FrameSelector


def _frames(n: int, w: int = 64, h: int = 48) -> list[np.ndarray]:
    import cv2

    rng = np.random.default_rng(0)
    # Smooth content: 4:2:0 chroma subsampling would wreck per-pixel colour noise.
    base = cv2.GaussianBlur(rng.integers(0, 255, (h, w * 2, 3), dtype=np.uint8), (0, 0), 2.0)
    return [np.ascontiguousarray(np.roll(base, 3 * i, axis=1)[:, :w]) for i in range(n)]


def _video(path, frames, fps=25):
    with VideoWriter(path, frames[0].shape[1], frames[0].shape[0], fps) as video:
        for f in frames:
            video.write(f)
    return path


def test_every_frame_is_decoded_once_in_order_with_its_index(tmp_path):
    frames = _frames(30)
    path = _video(tmp_path / "a.avi", frames)
    info = probe_video(path)
    assert (info.width, info.height, info.fps, info.n_frames, info.codec) == (64, 48, 25.0, 30, "mpeg4")
    decoded = list(decode_frames(path, threads=2))
    assert [d.index for d in decoded] == list(range(30))
    for d, f in zip(decoded, frames):
        assert d.rgb.shape == (48, 64, 3) and d.rgb.dtype == np.uint8
        assert np.abs(d.rgb.astype(int) - f).mean() < 6  # lossy codec, the same picture


def test_mov_at_50_fps_numbers_frames_from_timestamps(tmp_path):
    path = _video(tmp_path / "b.mov", _frames(12), fps=50)
    assert probe_video(path).fps == 50.0
    assert [d.index for d in decode_frames(path)] == list(range(12))


def test_truncated_video_is_an_error_naming_the_file(tmp_path):
    path = _video(tmp_path / "c.avi", _frames(40))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"c\.avi: truncated: the header says 40 frames"):
        list(decode_frames(path))


def test_not_a_video_is_an_error(tmp_path):
    path = tmp_path / "d.avi"
    path.write_bytes(b"not a video at all" * 100)
    with pytest.raises(InputError, match=r"d\.avi: cannot open as a video"):
        probe_video(path)
    with pytest.raises(InputError, match="no such video file"):
        list(decode_frames(tmp_path / "missing.avi"))


def test_frame_selector_subsamples_50_to_25_fps_and_stops_at_max_frames():
    keep = FrameSelector(50.0, 25.0, None)
    assert [i for i in range(10) if keep.keep(i)] == [0, 2, 4, 6, 8]
    keep = FrameSelector(50.0, 12.0, None)
    kept = [i for i in range(100) if keep.keep(i)]
    assert len(kept) == 24 and kept[:3] == [0, 5, 9]
    keep = FrameSelector(25.0, 30.0, 3)  # a higher target keeps every frame
    assert [i for i in range(10) if keep.keep(i)] == [0, 1, 2] and keep.full


def test_bt601_420_frames_come_as_planes_and_rgb_is_pyav_conversion(tmp_path):
    import av

    frames = _frames(3)
    path = _video(tmp_path / "a.avi", frames)
    with av.open(str(path)) as container:
        expected = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    decoded = list(decode_frames(path))
    assert all(d.yuv is not None for d in decoded)
    assert decoded[0].yuv.y.shape == (48, 64) and decoded[0].yuv.u.shape == (24, 32)
    assert decoded[0].yuv.shape == (48, 64, 3)
    for d, e in zip(decoded, expected):
        np.testing.assert_array_equal(d.rgb, e)
        np.testing.assert_array_equal(d.yuv.to_rgb(), e)


def test_which_frames_come_as_planes_and_with_which_colour_matrix():
    import av

    from prism.core.decode import Yuv420, yuv_to_rgb_matrix

    def frame(fmt="yuv420p", w=16, h=12, colorspace=None, color_range=None):
        f = av.VideoFrame(w, h, fmt)
        if colorspace is not None:
            f.colorspace = colorspace
        if color_range is not None:
            f.color_range = color_range
        return f

    def matrix_and_black(f):
        yuv = Yuv420.of(f)
        return None if yuv is None else (yuv.matrix.round(4).tolist(), yuv.black)

    bt601, bt709 = yuv_to_rgb_matrix(2, False), yuv_to_rgb_matrix(1, False)
    # The standard coefficients (ITU-R BT.601 and BT.709, limited range).
    np.testing.assert_allclose(bt601[:, :3], [[1.1644, 0, 1.5960], [1.1644, -0.3918, -0.8130], [1.1644, 2.0172, 0]],
                               atol=1e-4)
    np.testing.assert_allclose(bt709[:, :3], [[1.1644, 0, 1.7927], [1.1644, -0.2132, -0.5329], [1.1644, 2.1124, 0]],
                               atol=1e-4)
    np.testing.assert_allclose(bt601 @ [16, 128, 128, 1], 0, atol=1e-3)    # black
    np.testing.assert_allclose(bt709 @ [235, 128, 128, 1], 255, atol=1e-3)  # white
    assert matrix_and_black(frame()) == (bt601.round(4).tolist(), 16)       # unspecified: as swscale, BT.601
    assert matrix_and_black(frame(colorspace=5, color_range=1)) == (bt601.round(4).tolist(), 16)
    assert matrix_and_black(frame(colorspace=1)) == (bt709.round(4).tolist(), 16)
    full = yuv_to_rgb_matrix(2, True)
    np.testing.assert_allclose(full @ [255, 128, 128, 1], 255, atol=1e-3)
    assert matrix_and_black(frame(color_range=2)) == (full.round(4).tolist(), 0)
    assert matrix_and_black(frame("yuvj420p")) == (full.round(4).tolist(), 0)
    assert Yuv420.of(frame(colorspace=9)) is None       # BT.2020: PyAV converts it
    assert Yuv420.of(frame("yuv422p")) is None
    assert Yuv420.of(frame("rgb24")) is None
    assert Yuv420.of(frame(w=18, h=11)) is None         # odd height: chroma does not tile it


def test_a_source_frame_holds_rgb_or_planes():
    import av

    from prism.datasets.source import SourceFrame
    from prism.core.decode import Yuv420

    rgb = np.zeros((4, 6, 3), np.uint8)
    assert SourceFrame(0, rgb).shape == (4, 6, 3)
    yuv = Yuv420.of(av.VideoFrame(6, 4, "yuv420p"))
    frame = SourceFrame(1, None, yuv=yuv)
    assert frame.shape == (4, 6, 3) and frame.rgb_image().shape == (4, 6, 3)
    with pytest.raises(ValueError, match="rgb or yuv"):
        SourceFrame(2, None)
