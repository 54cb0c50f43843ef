"""DepthNet / PoseNet, Monodepth2's decoder key names, and loading a Monodepth2 weights folder."""

from __future__ import annotations

import pytest
import torch

from prism.core.errors import InputError, ShapeError
from prism.models.depth_decoder import DepthDecoder
from prism.models.depth_net import DepthNet
from prism.models.monodepth2 import load_monodepth2
from prism.models.pose_decoder import PoseDecoder
from prism.models.pose_net import PoseNet
from prism.models.resnet import ResNet

ENC18 = (64, 64, 128, 256, 512)


def monodepth2_depth_keys() -> list[tuple[str, tuple[int, ...]]]:
    """Keys of Monodepth2's depth.pth for a ResNet-18 encoder, from networks/depth_decoder.py:
    ModuleList ``decoder`` = upconv (4,0), (4,1), (3,0), ..., (0,1) [ConvBlock -> conv.conv],
    then dispconv 0..3 [Conv3x3 -> conv]; decoder channels 16, 32, 64, 128, 256."""
    dec = (16, 32, 64, 128, 256)
    shapes = [  # (in, out) per ConvBlock in ModuleList order
        (512, 256), (256 + 256, 256), (256, 128), (128 + 128, 128), (128, 64), (64 + 64, 64),
        (64, 32), (32 + 64, 32), (32, 16), (16, 16),
    ]
    keys = []
    for k, (cin, cout) in enumerate(shapes):
        keys += [(f"decoder.{k}.conv.conv.weight", (cout, cin, 3, 3)), (f"decoder.{k}.conv.conv.bias", (cout,))]
    for s in range(4):
        keys += [(f"decoder.{10 + s}.conv.weight", (1, dec[s], 3, 3)), (f"decoder.{10 + s}.conv.bias", (1,))]
    return keys


def test_depth_decoder_keys_match_monodepth2_depth_pth():
    state = DepthDecoder(ENC18).state_dict()
    expected = monodepth2_depth_keys()
    assert list(state) == [k for k, _ in expected]
    assert all(tuple(state[k].shape) == s for k, s in expected)


def test_pose_decoder_keys_match_monodepth2_pose_pth():
    # networks/pose_decoder.py: ModuleList ``net`` = squeeze, pose 0, pose 1, pose 2;
    # the trainer builds it with num_input_features=1, num_frames_to_predict_for=2.
    state = PoseDecoder(ENC18).state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == {
        "net.0.weight": (256, 512, 1, 1), "net.0.bias": (256,),
        "net.1.weight": (256, 256, 3, 3), "net.1.bias": (256,),
        "net.2.weight": (256, 256, 3, 3), "net.2.bias": (256,),
        "net.3.weight": (12, 256, 1, 1), "net.3.bias": (12,),
    }


def test_depth_net_returns_four_sigmoid_scales_and_stores_nothing():
    net = DepthNet(18, extra_channels=1).eval()
    with torch.no_grad():
        disps = net(torch.rand(1, 4, 64, 96))
    assert [tuple(d.shape) for d in disps] == [(1, 1, 64, 96), (1, 1, 32, 48), (1, 1, 16, 24), (1, 1, 8, 12)]
    assert all(float(d.min()) > 0 and float(d.max()) < 1 for d in disps)
    assert not hasattr(net.decoder, "outputs") and not hasattr(net.encoder, "features")


def test_depth_net_rejects_sides_not_multiple_of_32_and_wrong_channels():
    net = DepthNet(18)
    with pytest.raises(ShapeError):
        net(torch.rand(1, 3, 48, 64))
    with pytest.raises(ShapeError):
        net(torch.rand(1, 4, 64, 64))


def test_pose_decoder_scales_by_0_01_and_orders_axisangle_then_translation():
    dec = PoseDecoder(ENC18)
    with torch.no_grad():
        for conv in dec.net:
            conv.weight.zero_()
            conv.bias.zero_()
        dec.net[3].bias.copy_(torch.arange(12.0))
    axisangle, translation = dec([torch.rand(2, 512, 2, 3)])
    assert axisangle.shape == (2, 2, 3) and translation.shape == (2, 2, 3)
    torch.testing.assert_close(axisangle[0], 0.01 * torch.tensor([[0.0, 1, 2], [6, 7, 8]]))
    torch.testing.assert_close(translation[1], 0.01 * torch.tensor([[3.0, 4, 5], [9, 10, 11]]))


def test_pose_net_concatenates_frames_per_image_block_in_temporal_order():
    net = PoseNet(18, extra_channels_per_image=1).eval()
    seen = {}
    net.encoder.encoder.conv1.register_forward_pre_hook(lambda m, args: seen.setdefault("x", args[0]))
    a, b = torch.rand(1, 4, 64, 64), torch.rand(1, 4, 64, 64)
    with torch.no_grad():
        out = net(a, b)
    assert out.axisangle.shape == (1, 1, 3) and out.translation.shape == (1, 1, 3)
    torch.testing.assert_close(seen["x"], (torch.cat([a, b], dim=1) - 0.45) / 0.225)


def test_pose_net_rejects_mismatched_frames():
    net = PoseNet(18)
    with pytest.raises(ShapeError):
        net(torch.rand(1, 4, 64, 64), torch.rand(1, 4, 64, 64))
    with pytest.raises(ShapeError):
        net(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 32, 64))


def test_saved_state_dicts_reload_strictly():
    for make in (lambda: DepthNet(18, 1), lambda: PoseNet(18, 1)):
        a, b = make(), make()
        b.load_state_dict(a.state_dict(), strict=True)


def _fake_monodepth2_folder(tmp_path):
    """A folder with Monodepth2's four files and key names, built from our own modules."""
    torch.manual_seed(4)
    enc = {f"encoder.{k}": v for k, v in ResNet(18, 3, num_classes=1000).state_dict().items()}
    enc.update(height=192, width=640, use_stereo=False)
    torch.save(enc, tmp_path / "encoder.pth")
    torch.save(DepthDecoder(ENC18).state_dict(), tmp_path / "depth.pth")
    pose_enc = {f"encoder.{k}": v for k, v in ResNet(18, 6, num_classes=1000).state_dict().items()}
    torch.save(pose_enc, tmp_path / "pose_encoder.pth")
    torch.save(PoseDecoder(ENC18).state_dict(), tmp_path / "pose.pth")
    return enc, pose_enc


def test_monodepth2_folder_loads_with_extra_channels_initialised_as_documented(tmp_path):
    enc, pose_enc = _fake_monodepth2_folder(tmp_path)
    depth, pose = DepthNet(18, extra_channels=1), PoseNet(18, extra_channels_per_image=1)
    reports = load_monodepth2(depth, pose, tmp_path)
    assert set(reports) == {"encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth"}
    assert all(r.ok for r in reports.values())
    skipped = dict(reports["encoder.pth"].skipped)
    assert set(skipped) == {"encoder.fc.weight", "encoder.fc.bias", "height", "width", "use_stereo"}
    assert "640" in skipped["width"]
    assert [k for k, _ in reports["pose_encoder.pth"].skipped] == ["encoder.fc.weight", "encoder.fc.bias"]

    w = enc["encoder.conv1.weight"]
    got = depth.encoder.encoder.conv1.weight
    torch.testing.assert_close(got[:, :3], w)
    torch.testing.assert_close(got[:, 3:], w.mean(1, keepdim=True))

    pw = pose_enc["encoder.conv1.weight"]  # (64, 6, 7, 7): [RGB_a, RGB_b]
    got = pose.encoder.encoder.conv1.weight  # (64, 8, 7, 7): [RGB_a, A_a, RGB_b, A_b]
    torch.testing.assert_close(got[:, 0:3], pw[:, 0:3])
    torch.testing.assert_close(got[:, 3:4], pw[:, 0:3].mean(1, keepdim=True))
    torch.testing.assert_close(got[:, 4:7], pw[:, 3:6])
    torch.testing.assert_close(got[:, 7:8], pw[:, 3:6].mean(1, keepdim=True))

    depth_file = torch.load(tmp_path / "depth.pth", weights_only=True)
    torch.testing.assert_close(depth.decoder.decoder[13].conv.weight, depth_file["decoder.13.conv.weight"])
    torch.testing.assert_close(pose.decoder.net[3].bias, torch.load(tmp_path / "pose.pth", weights_only=True)["net.3.bias"])


def test_monodepth2_rgb_models_load_unchanged(tmp_path):
    enc, _ = _fake_monodepth2_folder(tmp_path)
    depth = DepthNet(18)
    reports = load_monodepth2(depth, None, tmp_path)
    assert set(reports) == {"encoder.pth", "depth.pth"}
    assert reports["encoder.pth"].adapted == ()
    torch.testing.assert_close(depth.encoder.encoder.conv1.weight, enc["encoder.conv1.weight"])


def test_monodepth2_wrong_file_shape_names_key_and_shapes(tmp_path):
    _fake_monodepth2_folder(tmp_path)
    state = torch.load(tmp_path / "depth.pth", weights_only=True)
    state["decoder.0.conv.conv.weight"] = torch.zeros(256, 256, 3, 3)
    torch.save(state, tmp_path / "depth.pth")
    with pytest.raises(InputError, match=r"decoder\.0\.conv\.conv\.weight.*\(256, 256, 3, 3\).*\(256, 512, 3, 3\)"):
        load_monodepth2(DepthNet(18), None, tmp_path)


def test_monodepth2_missing_folder_or_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="folder not found"):
        load_monodepth2(DepthNet(18), None, tmp_path / "nope")
    with pytest.raises(InputError, match="not found"):
        load_monodepth2(None, PoseNet(18), tmp_path)
