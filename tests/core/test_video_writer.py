"""The shared PyAV video writer: encoder choice, frame size rules, exact rates, typed errors."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest

from prism.core.errors import PrismError, ShapeError
from prism.core.video_writer import DEFAULT_ENCODERS, Encoder, VideoWriter, has_encoder


def frames(n: int, w: int, h: int, seed: int = 0) -> list[np.ndarray]:
    """Smooth seeded RGB frames (a horizontal ramp plus a moving block), uint8."""
    rng = np.random.default_rng(seed)
    ramp = np.linspace(40, 200, w, dtype=np.float64)[None, :, None] * np.ones((h, 1, 3))
    out = []
    for i in range(n):
        f = ramp.copy()
        f[2:6, i:i + 4] = rng.uniform(100, 255, 3)
        out.append(f.astype(np.uint8))
    return out


def decode(path: Path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return decoded, stream.codec_context.name, stream.average_rate


def test_default_encoder_is_the_first_available_of_libx264_and_mpeg4(tmp_path):
    expected = next(e.codec for e in DEFAULT_ENCODERS if has_encoder(e.codec))
    with VideoWriter(tmp_path / "v.mp4", 25) as video:
        assert video.codec is None  # no size given: opened at the first frame
        for f in frames(3, 32, 24):
            video.write(f)
        assert video.codec == expected and video.frames == 3
    decoded, codec, rate = decode(tmp_path / "v.mp4")
    assert len(decoded) == 3 and codec == {"libx264": "h264"}.get(expected, expected) and rate == 25


def test_odd_sides_of_the_first_frame_are_padded_with_black(tmp_path):
    written = frames(2, 33, 25)
    with VideoWriter(tmp_path / "v.mp4", 10, encoders=(Encoder("mpeg4", {"qscale": "2"}),)) as video:
        for f in written:
            video.write(f)
    decoded, _, _ = decode(tmp_path / "v.mp4")
    assert [d.shape for d in decoded] == [(26, 34, 3)] * 2
    for got, want in zip(decoded, written):
        assert np.abs(got[:25, :33].astype(int) - want.astype(int)).mean() < 4
        # The added row and column are black, up to the codec's blur across the edge.
        assert got[25, :30].mean() < 40 and got[:22, 33].mean() < 40


def test_a_fixed_size_rejects_frames_of_another_shape_or_dtype(tmp_path):
    with VideoWriter(tmp_path / "v.avi", 25, encoders=(Encoder("mpeg4"),), size=(32, 24)) as video:
        assert (video.width, video.height, video.codec) == (32, 24, "mpeg4")  # opened at once
        video.write(frames(1, 32, 24)[0])
        with pytest.raises(ShapeError, match=r"v\.avi frame 1"):
            video.write(frames(1, 34, 24)[0])
        with pytest.raises(ShapeError, match="uint8"):
            video.write(frames(1, 32, 24)[0].astype(np.float32))
        assert video.frames == 1


def test_frames_after_the_first_must_keep_its_size(tmp_path):
    with VideoWriter(tmp_path / "v.mp4", 25) as video:
        video.write(frames(1, 33, 25)[0])
        video.write(frames(1, 34, 26)[0])  # the first frame's padded size: accepted
        with pytest.raises(ShapeError, match="frame 2"):
            video.write(frames(1, 40, 24)[0])


def test_an_unavailable_encoder_falls_through_to_the_next(tmp_path):
    encoders = (Encoder("no-such-encoder"), Encoder("mpeg4"))
    with VideoWriter(tmp_path / "v.avi", 25, encoders=encoders, size=(32, 24)) as video:
        video.write(frames(1, 32, 24)[0])
    assert video.codec == "mpeg4" and decode(tmp_path / "v.avi")[1] == "mpeg4"


def test_no_available_encoder_is_a_prism_error_naming_what_was_tried(tmp_path):
    with pytest.raises(PrismError, match=r"v\.avi: no video encoder available \(tried nope-a, nope-b\)"):
        VideoWriter(tmp_path / "v.avi", 25, encoders=(Encoder("nope-a"), Encoder("nope-b")), size=(32, 24))


@pytest.mark.parametrize(("fps", "rate"), [(Fraction(30000, 1001), Fraction(30000, 1001)), (12.5, Fraction(25, 2)),
                                           (30000 / 1001, Fraction(30000, 1001))])
def test_the_container_rate_is_exact(tmp_path, fps, rate):
    with VideoWriter(tmp_path / "v.mov", fps, encoders=(Encoder("mpeg4"),), size=(32, 24)) as video:
        for f in frames(2, 32, 24):
            video.write(f)
    assert decode(tmp_path / "v.mov")[2] == rate


def test_a_writer_closed_before_any_frame_writes_nothing(tmp_path):
    video = VideoWriter(tmp_path / "v.mp4", 25)
    video.close()
    video.close()
    assert not (tmp_path / "v.mp4").exists() and video.frames == 0
