"""LumNet (SHADeS decomposition): released key names and shapes, outputs, loading."""

from __future__ import annotations

import pytest
import torch

from prism.core.errors import InputError, ShapeError
from prism.models.lumnet import DecomposeDecoder, LumNet, load_shades
from prism.models.resnet import ResNet

ENC18 = (64, 64, 128, 256, 512)


def shades_decompose_keys() -> list[tuple[str, tuple[int, ...]]]:
    """Keys of decompose.pth, from IID-SfMLearner's networks/decompose_decoder.py (SHADeS's base):
    ModuleList ``decoder`` = upconv_R (4,0), (4,1), ..., (0,1) [ConvBlock], upconv_L 0, upconv_L 1
    [ConvBlock], decompose_R_conv [Conv3x3, 32 -> 3], decompose_L_conv [1x1 Conv2d, 32 -> 1];
    decoder channels 32, 64, 64, 128, 256; ResNet-18 encoder channels 64, 64, 128, 256, 512."""
    blocks = [  # (in, out) per ConvBlock
        (512, 256), (256 + 256, 256), (256, 128), (128 + 128, 128), (128, 64), (64 + 64, 64),
        (64, 64), (64 + 64, 64), (64, 32), (32, 32),
        (64, 32), (32 + 32, 32),
    ]
    keys = []
    for k, (cin, cout) in enumerate(blocks):
        keys += [(f"decoder.{k}.conv.conv.weight", (cout, cin, 3, 3)), (f"decoder.{k}.conv.conv.bias", (cout,))]
    keys += [("decoder.12.conv.weight", (3, 32, 3, 3)), ("decoder.12.conv.bias", (3,)),
             ("decoder.13.weight", (1, 32, 1, 1)), ("decoder.13.bias", (1,))]
    return keys


def test_decoder_keys_and_shapes_match_shades_decompose_pth():
    state = DecomposeDecoder(ENC18).state_dict()
    expected = shades_decompose_keys()
    assert list(state) == [k for k, _ in expected]
    assert all(tuple(state[k].shape) == s for k, s in expected)


def test_specular_mask_head_adds_decoder_14():
    state = DecomposeDecoder(ENC18, specular_mask_head=True).state_dict()
    assert tuple(state["decoder.14.weight"].shape) == (1, 32, 1, 1)


def test_encoder_keys_are_monodepth2_resnet18_without_classifier():
    keys = list(LumNet().encoder.state_dict())
    expected = [f"encoder.{k}" for k in ResNet(18, 3, 1000).state_dict() if not k.startswith("fc.")]
    assert keys == expected


def test_outputs_are_in_unit_range_with_expected_shapes_and_raw_input():
    net = LumNet().eval()
    assert net.encoder.normalize is False  # SHADeS feeds the raw [0, 1] image
    with torch.no_grad():
        out = net(torch.rand(2, 3, 64, 96))
        lum = net.luminance(torch.rand(1, 3, 64, 64))
    assert tuple(out.albedo.shape) == (2, 3, 64, 96) and tuple(out.shading.shape) == (2, 1, 64, 96)
    assert out.specular_mask is None
    for t in (out.albedo, out.shading, lum):
        assert float(t.min()) >= 0.0 and float(t.max()) <= 1.0
    assert tuple(lum.shape) == (1, 1, 64, 64)


def test_rejects_sides_not_multiple_of_32():
    with pytest.raises(ShapeError):
        LumNet()(torch.rand(1, 3, 48, 64))


def _save_shades(tmp_path, mask_head=False):
    torch.manual_seed(7)
    enc = {f"encoder.{k}": v for k, v in ResNet(18, 3, num_classes=1000).state_dict().items()}
    torch.save(enc, tmp_path / "decompose_encoder.pth")
    dec = DecomposeDecoder(ENC18, specular_mask_head=mask_head).state_dict()
    torch.save(dec, tmp_path / "decompose.pth")
    return enc, dec


def test_released_files_load_and_classifier_is_reported(tmp_path):
    enc, dec = _save_shades(tmp_path)
    net = LumNet()
    reports = load_shades(net, tmp_path)
    assert all(r.ok for r in reports.values())
    assert [k for k, _ in reports["decompose_encoder.pth"].skipped] == ["encoder.fc.weight", "encoder.fc.bias"]
    assert len(reports["decompose.pth"].loaded) == 28
    torch.testing.assert_close(net.decoder.decoder[13].weight, dec["decoder.13.weight"])
    torch.testing.assert_close(net.encoder.encoder.conv1.weight, enc["encoder.conv1.weight"])
    again = LumNet()
    again.load_state_dict(net.state_dict(), strict=True)


def test_mask_head_file_needs_the_mask_head(tmp_path):
    _save_shades(tmp_path, mask_head=True)
    with pytest.raises(InputError, match=r"unexpected keys \['decoder\.14\.weight', 'decoder\.14\.bias'\]"):
        load_shades(LumNet(), tmp_path)
    reports = load_shades(LumNet(specular_mask_head=True), tmp_path)
    assert reports["decompose.pth"].ok


def test_explicit_paths_and_missing_arguments(tmp_path):
    _save_shades(tmp_path)
    load_shades(LumNet(), encoder_path=tmp_path / "decompose_encoder.pth", decoder_path=tmp_path / "decompose.pth")
    with pytest.raises(InputError):
        load_shades(LumNet())
