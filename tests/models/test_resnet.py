"""ResNet with torchvision names, the Monodepth2 encoder, first-conv widening, torchvision-file loading."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from prism.core.errors import InputError, ShapeError
from prism.models.resnet import ResNet, ResnetEncoder, load_torchvision_resnet, widen_first_conv


def _bn(prefix: str, c: int) -> list[tuple[str, tuple[int, ...]]]:
    return [(f"{prefix}.weight", (c,)), (f"{prefix}.bias", (c,)), (f"{prefix}.running_mean", (c,)),
            (f"{prefix}.running_var", (c,)), (f"{prefix}.num_batches_tracked", ())]


def torchvision_resnet18_keys() -> list[tuple[str, tuple[int, ...]]]:
    """torchvision's resnet18 state dict, written from its published architecture (He et al., 2016;
    torchvision.models.resnet): conv1 7x7/2, bn1, four stages of two BasicBlocks with 64, 128, 256,
    512 channels, a 1x1/2 projection (downsample.0 conv, downsample.1 BN) in the first block of
    stages 2-4, and fc 512 -> 1000."""
    keys = [("conv1.weight", (64, 3, 7, 7))] + _bn("bn1", 64)
    inplanes = 64
    for stage, planes in enumerate((64, 128, 256, 512), start=1):
        for block in range(2):
            p = f"layer{stage}.{block}"
            keys.append((f"{p}.conv1.weight", (planes, inplanes, 3, 3)))
            keys += _bn(f"{p}.bn1", planes)
            keys.append((f"{p}.conv2.weight", (planes, planes, 3, 3)))
            keys += _bn(f"{p}.bn2", planes)
            if block == 0 and stage > 1:
                keys.append((f"{p}.downsample.0.weight", (planes, inplanes, 1, 1)))
                keys += _bn(f"{p}.downsample.1", planes)
            inplanes = planes
    return keys + [("fc.weight", (1000, 512)), ("fc.bias", (1000,))]


def test_resnet18_state_dict_keys_and_shapes_equal_torchvision():
    state = ResNet(18, 3, num_classes=1000).state_dict()
    expected = torchvision_resnet18_keys()
    assert [k for k, _ in expected] == list(state)
    assert all(tuple(state[k].shape) == shape for k, shape in expected)


@pytest.mark.parametrize("num_layers, count", [(18, 11_689_512), (34, 21_797_672), (50, 25_557_032)])
def test_parameter_counts_equal_torchvision_published_counts(num_layers, count):
    assert sum(p.numel() for p in ResNet(num_layers, 3, 1000).parameters()) == count


def test_resnet50_uses_bottlenecks_with_stride_on_the_3x3_conv():
    state = ResNet(50).state_dict()
    assert tuple(state["layer1.0.conv3.weight"].shape) == (256, 64, 1, 1)
    assert tuple(state["layer1.0.downsample.0.weight"].shape) == (256, 64, 1, 1)
    model = ResNet(50)
    assert model.layer2[0].conv2.stride == (2, 2) and model.layer2[0].conv1.stride == (1, 1)


def test_encoder_has_no_classifier_and_prefixes_keys_like_monodepth2():
    keys = list(ResnetEncoder(18).state_dict())
    assert keys[0] == "encoder.conv1.weight"
    assert not any(".fc." in k for k in keys)
    assert len(keys) == len(torchvision_resnet18_keys()) - 2


@pytest.mark.parametrize("num_layers, channels", [(18, (64, 64, 128, 256, 512)), (50, (64, 256, 512, 1024, 2048))])
def test_encoder_returns_five_maps_with_num_ch_enc_channels(num_layers, channels):
    enc = ResnetEncoder(num_layers, 4).eval()
    assert enc.num_ch_enc == channels
    with torch.no_grad():
        feats = enc(torch.rand(1, 4, 32, 64))
    assert [tuple(f.shape) for f in feats] == [
        (1, c, 32 // 2 ** (i + 1), 64 // 2 ** (i + 1)) for i, c in enumerate(channels)
    ]


def test_encoder_normalisation_is_monodepth2s_and_can_be_turned_off():
    torch.manual_seed(0)
    on = ResnetEncoder(18, 3, normalize=True).eval()
    off = ResnetEncoder(18, 3, normalize=False).eval()
    off.load_state_dict(on.state_dict())
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        a = on(x)[-1]
        b = off((x - 0.45) / 0.225)[-1]
    torch.testing.assert_close(a, b)


def test_encoder_rejects_wrong_channel_count():
    with pytest.raises(ShapeError, match=r"\(B, 8, H, W\)"):
        ResnetEncoder(18, 8, num_images=2)(torch.rand(1, 6, 32, 32))
    with pytest.raises(ValueError):
        ResnetEncoder(18, 7, num_images=2)


@pytest.mark.parametrize("num_images, extra", [(1, 1), (2, 1), (2, 2), (3, 0)])
def test_widened_conv_equals_original_for_equal_frames_with_zero_extra_channels(num_images, extra):
    torch.manual_seed(1)
    w = torch.randn(64, 3, 7, 7, dtype=torch.float64)  # float64: the sums differ only by rounding
    widened, _ = widen_first_conv(w, num_images, 3 + extra)
    assert widened.shape == (64, num_images * (3 + extra), 7, 7)
    rgb = torch.rand(2, 3, 20, 20, dtype=torch.float64)
    block = torch.cat([rgb, torch.zeros(2, extra, 20, 20, dtype=torch.float64)], dim=1)
    x = torch.cat([block] * num_images, dim=1)
    torch.testing.assert_close(F.conv2d(x, widened, stride=2, padding=3), F.conv2d(rgb, w, stride=2, padding=3))


def test_widened_extra_channel_responds_like_the_mean_rgb_kernel():
    # For equal frames [RGB, A] x 2: out = conv(rgb, W) + conv(A, mean_c W), the documented init.
    torch.manual_seed(2)
    w = torch.randn(16, 3, 3, 3, dtype=torch.float64)
    widened, _ = widen_first_conv(w, 2, 4)
    rgb, a = torch.rand(1, 3, 9, 9, dtype=torch.float64), torch.rand(1, 1, 9, 9, dtype=torch.float64)
    x = torch.cat([rgb, a, rgb, a], dim=1)
    expected = F.conv2d(rgb, w) + F.conv2d(a, w.mean(dim=1, keepdim=True))
    torch.testing.assert_close(F.conv2d(x, widened), expected)
    # and the per-block layout is [RGB/2, mean/2, RGB/2, mean/2]
    torch.testing.assert_close(widened[:, 0:3], w / 2)
    torch.testing.assert_close(widened[:, 3:4], w.mean(1, keepdim=True) / 2)
    torch.testing.assert_close(widened[:, 4:7], w / 2)


def test_widening_keeps_per_image_rgb_blocks_of_a_two_image_source():
    w = torch.randn(8, 6, 3, 3)
    widened, note = widen_first_conv(w, 2, 4)
    torch.testing.assert_close(widened[:, 0:3], w[:, 0:3])
    torch.testing.assert_close(widened[:, 3:4], w[:, 0:3].mean(1, keepdim=True))
    torch.testing.assert_close(widened[:, 4:7], w[:, 3:6])
    torch.testing.assert_close(widened[:, 7:8], w[:, 3:6].mean(1, keepdim=True))
    assert "kept" in note


def test_widening_zero_init_and_bad_source_are_explicit():
    w = torch.randn(8, 3, 3, 3)
    widened, _ = widen_first_conv(w, 1, 5, extra_init="zero")
    assert torch.count_nonzero(widened[:, 3:]) == 0
    with pytest.raises(ValueError, match="input channels"):
        widen_first_conv(torch.randn(8, 4, 3, 3), 2, 3)


def _save_torchvision_file(tmp_path, num_layers=18, drop_batches_tracked=False):
    torch.manual_seed(3)
    state = ResNet(num_layers, 3, num_classes=1000).state_dict()
    if drop_batches_tracked:  # the older torchvision files predate num_batches_tracked
        state = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    path = tmp_path / f"resnet{num_layers}.pth"
    torch.save(state, path)
    return path, state


def test_torchvision_file_loads_into_widened_encoder_with_report(tmp_path):
    path, state = _save_torchvision_file(tmp_path)
    enc = ResnetEncoder(18, 4)
    report = load_torchvision_resnet(enc, path)
    assert report.ok
    assert sorted(k for k, _ in report.skipped) == ["encoder.fc.bias", "encoder.fc.weight"]
    assert [k for k, _ in report.adapted] == ["encoder.conv1.weight"]
    assert "(64, 3, 7, 7) -> (64, 4, 7, 7)" in report.adapted[0][1]
    w = state["conv1.weight"]
    torch.testing.assert_close(enc.encoder.conv1.weight[:, :3], w)
    torch.testing.assert_close(enc.encoder.conv1.weight[:, 3:], w.mean(1, keepdim=True))
    torch.testing.assert_close(enc.encoder.layer4[1].bn2.running_var, state["layer4.1.bn2.running_var"])


def test_torchvision_file_gives_identical_features_in_a_3_channel_encoder(tmp_path):
    path, _ = _save_torchvision_file(tmp_path)
    source = ResNet(18, 3, num_classes=1000)
    source.load_state_dict(torch.load(path, weights_only=True))
    enc = ResnetEncoder(18, 3, normalize=False)
    load_torchvision_resnet(enc, path)
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(enc.eval()(x)[-1], source.eval().features(x)[-1])


def test_file_without_num_batches_tracked_reports_them_defaulted(tmp_path):
    path, _ = _save_torchvision_file(tmp_path, drop_batches_tracked=True)
    report = load_torchvision_resnet(ResnetEncoder(18), path)
    assert report.ok and len(report.defaulted) == 20


def test_wrong_shape_is_an_input_error_naming_key_and_both_shapes(tmp_path):
    path, state = _save_torchvision_file(tmp_path)
    state["layer1.0.conv1.weight"] = torch.zeros(64, 64, 1, 1)
    torch.save(state, path)
    with pytest.raises(InputError, match=r"encoder\.layer1\.0\.conv1\.weight.*\(64, 64, 1, 1\).*\(64, 64, 3, 3\)"):
        load_torchvision_resnet(ResnetEncoder(18), path)


def test_missing_and_unexpected_keys_raise_or_are_reported(tmp_path):
    path, state = _save_torchvision_file(tmp_path)
    del state["layer3.0.bn1.bias"]
    state["extra.weight"] = torch.zeros(1)
    torch.save(state, path)
    with pytest.raises(InputError, match=r"missing keys \['encoder\.layer3\.0\.bn1\.bias'\]"):
        load_torchvision_resnet(ResnetEncoder(18), path)
    report = load_torchvision_resnet(ResnetEncoder(18), path, strict=False)
    assert report.missing == ("encoder.layer3.0.bn1.bias",)
    assert report.unexpected == ("encoder.extra.weight",)
    assert not report.ok


def test_resnet50_file_into_resnet18_encoder_is_refused(tmp_path):
    path, _ = _save_torchvision_file(tmp_path, num_layers=50)
    with pytest.raises(InputError):
        load_torchvision_resnet(ResnetEncoder(18), path)


def test_unreadable_or_absent_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_torchvision_resnet(ResnetEncoder(18), tmp_path / "absent.pth")
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a pickle")
    with pytest.raises(InputError, match="not a plain weights file|cannot be read as a PyTorch weights file"):
        load_torchvision_resnet(ResnetEncoder(18), bad)


def test_saved_state_dict_reloads_strictly():
    a, b = ResnetEncoder(34, 5), ResnetEncoder(34, 5)
    b.load_state_dict(a.state_dict(), strict=True)
    torch.testing.assert_close(b.encoder.conv1.weight, a.encoder.conv1.weight)
