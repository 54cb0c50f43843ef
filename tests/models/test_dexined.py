"""DexiNed: official key names and shapes, parameter count, output shapes; EdgeNet's input convention."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from prism.core.errors import InputError, ShapeError
from prism.models.dexined import BGR_MEAN, DexiNed, EdgeNet, load_dexined

FIXTURE = Path(__file__).parent / "fixtures" / "dexined_keys.txt"
#: Parameters of the official DexiNed (xavysp/DexiNed model.py; "35.2 M" as usually quoted).
DEXINED_PARAMETERS = 35_215_245


def official_keys() -> list[tuple[str, tuple[int, ...]]]:
    rows = []
    for line in FIXTURE.read_text().splitlines():
        if line and not line.startswith("#"):
            key, shape = line.split()
            rows.append((key, () if shape == "-" else tuple(int(s) for s in shape.split(","))))
    return rows


@pytest.fixture(scope="module")
def edgenet() -> EdgeNet:
    torch.manual_seed(0)
    return EdgeNet().eval()


def test_state_dict_keys_and_shapes_equal_the_official_checkpoint(edgenet):
    state = edgenet.dexined.state_dict()
    expected = official_keys()
    assert len(expected) == 319
    assert list(state) == [k for k, _ in expected]
    assert all(tuple(state[k].shape) == s for k, s in expected)


def test_parameter_count_equals_the_published_model(edgenet):
    assert sum(p.numel() for p in edgenet.dexined.parameters()) == DEXINED_PARAMETERS


@pytest.mark.parametrize("hw", [(16, 32), (32, 48)])
def test_dexined_gives_seven_full_size_logit_maps(edgenet, hw):
    net = edgenet.dexined
    with torch.no_grad():
        outs = net(torch.randn(1, 3, *hw))
    assert len(outs) == 7 and all(tuple(o.shape) == (1, 1, *hw) for o in outs)


def test_dexined_rejects_sides_not_multiple_of_16(edgenet):
    with pytest.raises(ShapeError, match="multiples of 16"):
        edgenet.dexined(torch.randn(1, 3, 40, 64))


@pytest.mark.parametrize("hw", [(20, 45), (33, 17)])
def test_edgenet_pads_and_crops_any_size(edgenet, hw):
    with torch.no_grad():
        logits = edgenet(torch.rand(1, 3, *hw))
        mean = edgenet.edge_map(torch.rand(1, 3, *hw))
        fused = edgenet.edge_map(torch.rand(1, 3, *hw), output="fused")
    assert len(logits) == 7 and all(tuple(o.shape) == (1, 1, *hw) for o in logits)
    for m in (mean, fused):
        assert tuple(m.shape) == (1, 1, *hw)
        assert float(m.min()) >= 0.0 and float(m.max()) <= 1.0


def test_mean_edge_map_is_the_mean_of_min_max_normalised_sigmoids(edgenet):
    x = torch.rand(2, 3, 48, 32)
    with torch.no_grad():
        logits = edgenet(x)
        got = edgenet.edge_map(x)
    expected = torch.zeros(2, 1, 48, 32)
    for b in range(2):
        for out in logits:
            s = torch.sigmoid(out[b, 0]).numpy().astype(np.float64)
            expected[b, 0] += torch.from_numpy((s - s.min()) / (s.max() - s.min())).float() / 7
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_prepare_converts_rgb_to_bgr_0_255_minus_mean_and_pads_by_replication(edgenet):
    rgb = torch.zeros(1, 3, 17, 20)
    rgb[0, 0] = 1.0  # pure red
    x = edgenet.prepare(rgb)
    assert tuple(x.shape) == (1, 3, 32, 32)
    torch.testing.assert_close(x[0, :, 0, 0], torch.tensor([-BGR_MEAN[0], -BGR_MEAN[1], 255.0 - BGR_MEAN[2]]))
    torch.testing.assert_close(x[0, :, 31, 31], x[0, :, 16, 19])


def test_uint8_and_float_inputs_agree(edgenet):
    frames = np.random.default_rng(5).integers(0, 256, size=(1, 32, 32, 3), dtype=np.uint8)
    u8 = EdgeNet.from_frames(frames)
    assert tuple(u8.shape) == (1, 3, 32, 32) and u8.dtype == torch.uint8
    torch.testing.assert_close(edgenet.prepare(u8), edgenet.prepare(u8.float() / 255.0), atol=1e-4, rtol=0)


def test_float_input_outside_unit_range_is_refused(edgenet):
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        edgenet.prepare(torch.full((1, 3, 16, 16), 200.0))


def test_official_checkpoint_loads_strictly_and_dataparallel_prefix_is_reported(edgenet, tmp_path):
    source = edgenet.dexined
    path = tmp_path / "10_model.pth"
    torch.save({f"module.{k}": v for k, v in source.state_dict().items()}, path)
    net = DexiNed()
    report = load_dexined(net, path)
    assert report.ok and len(report.loaded) == 319
    assert report.renamed == ("removed prefix 'module.' from 319 keys",)
    for key, value in source.state_dict().items():
        torch.testing.assert_close(net.state_dict()[key], value)
    edgenet.load_state_dict({f"dexined.{k}": v for k, v in net.state_dict().items()}, strict=True)


def test_load_dexined_accepts_the_edgenet_wrapper(edgenet, tmp_path):
    torch.save(edgenet.dexined.state_dict(), tmp_path / "plain.pth")
    report = load_dexined(edgenet, tmp_path / "plain.pth")
    assert report.ok and report.renamed == () and report.target == "DexiNed"


def test_checkpoint_missing_a_block_is_refused(edgenet, tmp_path):
    state = {k: v for k, v in edgenet.dexined.state_dict().items() if not k.startswith("side_5.")}
    torch.save(state, tmp_path / "partial.pth")
    with pytest.raises(InputError, match="side_5.conv.weight"):
        load_dexined(edgenet, tmp_path / "partial.pth")
