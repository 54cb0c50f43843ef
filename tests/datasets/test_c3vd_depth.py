"""C3VD's depth format, written once: encoding and decoding round trip within one code step."""

from __future__ import annotations

import numpy as np
import pytest

from prism.core.errors import InputError
from prism.datasets.c3vd_depth import DEPTH_MAX_CODE, DEPTH_RANGE_MM, decode_depth, encode_depth


def test_encoding_then_decoding_returns_the_depth_within_half_a_code_step():
    depth = np.random.default_rng(0).uniform(0.01, 99.99, size=(16, 20))
    back = decode_depth(encode_depth(depth), dtype=np.float64)
    step = DEPTH_RANGE_MM / DEPTH_MAX_CODE
    assert np.abs(back - depth).max() <= step / 2 + 1e-12
    assert decode_depth(encode_depth(depth)).dtype == np.float32


def test_unknown_depth_is_code_0_and_beyond_the_range_is_65535_read_back_as_invalid():
    depth = np.array([[0.0, -3.0, np.nan, 150.0, np.inf, 50.0]])
    code = encode_depth(depth)
    assert code.tolist() == [[0, 0, 0, 65535, 65535, round(50 / 100 * 65535)]]
    assert decode_depth(code)[0, :5].tolist() == [0.0] * 5
    masked = encode_depth(depth, valid=np.array([[1, 1, 1, 1, 1, 0]]))
    assert masked[0, 5] == 0 and masked[0, 3] == 65535


def test_decoding_names_the_file_of_a_code_that_is_not_16_bit():
    with pytest.raises(InputError, match="gt/0001_depth.tiff.*16-bit"):
        decode_depth(np.zeros((2, 2), np.uint8), "gt/0001_depth.tiff")
