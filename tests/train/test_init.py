"""Initialising a task from local files: Monodepth2, torchvision ResNet, prism checkpoints."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import torch

from prism.core.errors import InputError
from prism.train.checkpoint import save_checkpoint
from prism.train.init import init_record, initialise
from prism.models.resnet import ResNet
from prism.train.presets import preset_config
from prism.train.task import DepthPoseTask
from tests.train.monodepth2_files import monodepth2_folder as _monodepth2_folder


@pytest.fixture(scope="module")
def dlpe_task():
    return DepthPoseTask(preset_config("dlpe"))


def test_monodepth2_folder_loads_into_dlpe_with_extra_channels_as_documented(tmp_path: Path, dlpe_task):
    files = _monodepth2_folder(tmp_path / "mono_640x192")
    lines = initialise(dlpe_task, f"monodepth2:{tmp_path / 'mono_640x192'}")
    assert len(lines) == 4
    conv1_lines = [line for line in lines if "encoder.conv1.weight" in line]
    assert len(conv1_lines) == 2 and all("1 adapted" in line for line in conv1_lines)
    assert "encoder.pth" in conv1_lines[0] and "pose_encoder.pth" in conv1_lines[1]
    assert "(64, 3, 7, 7) -> (64, 4, 7, 7)" in conv1_lines[0] and "(64, 6, 7, 7) -> (64, 8, 7, 7)" in conv1_lines[1]
    assert all("mean RGB kernel" in line for line in conv1_lines)
    w = files["encoder.pth"]["encoder.conv1.weight"]  # (64, 3, 7, 7) -> DepthNet's [R, G, B, lum]
    got = dlpe_task.depth.encoder.encoder.conv1.weight
    torch.testing.assert_close(got[:, :3], w)
    torch.testing.assert_close(got[:, 3:], w.mean(1, keepdim=True))
    pw = files["pose_encoder.pth"]["encoder.conv1.weight"]  # (64, 6, 7, 7) -> [RGB_a, edge_a, RGB_b, edge_b]
    got = dlpe_task.pose.encoder.encoder.conv1.weight
    torch.testing.assert_close(got[:, 0:3], pw[:, 0:3])
    torch.testing.assert_close(got[:, 3:4], pw[:, 0:3].mean(1, keepdim=True))
    torch.testing.assert_close(got[:, 4:7], pw[:, 3:6])
    torch.testing.assert_close(got[:, 7:8], pw[:, 3:6].mean(1, keepdim=True))
    torch.testing.assert_close(dlpe_task.pose.decoder.net[3].bias, files["pose.pth"]["net.3.bias"])
    assert "5 skipped" in lines[0]  # fc.weight, fc.bias, height, width, use_stereo: reported, not dropped


def test_monodepth2_file_with_a_wrong_shape_is_a_clear_error(tmp_path: Path, dlpe_task):
    files = _monodepth2_folder(tmp_path / "m")
    files["encoder.pth"]["encoder.layer1.0.conv1.weight"] = torch.zeros(64, 32, 3, 3)
    torch.save(files["encoder.pth"], tmp_path / "m" / "encoder.pth")
    with pytest.raises(InputError, match=r"encoder\.pth: key 'encoder\.layer1\.0\.conv1\.weight': file holds shape "
                                         r"\(64, 32, 3, 3\), model expects \(64, 64, 3, 3\)"):
        initialise(dlpe_task, f"monodepth2:{tmp_path / 'm'}")


def test_monodepth2_file_with_an_unexpected_key_is_reported_not_dropped(tmp_path: Path, dlpe_task):
    files = _monodepth2_folder(tmp_path / "m")
    files["depth.pth"]["decoder.99.conv.weight"] = torch.zeros(1)
    torch.save(files["depth.pth"], tmp_path / "m" / "depth.pth")
    with pytest.raises(InputError, match=r"decoder\.99\.conv\.weight"):
        initialise(dlpe_task, f"monodepth2:{tmp_path / 'm'}")


def test_torchvision_resnet_file_fills_both_encoders(tmp_path: Path, dlpe_task):
    state = ResNet(18, 3, num_classes=1000).state_dict()
    torch.save(state, tmp_path / "resnet18.pth")
    lines = initialise(dlpe_task, f"resnet:{tmp_path / 'resnet18.pth'}")
    assert len(lines) == 2 and all("conv1.weight" in line for line in lines)
    torch.testing.assert_close(dlpe_task.depth.encoder.encoder.layer4[1].conv2.weight, state["layer4.1.conv2.weight"])
    torch.testing.assert_close(dlpe_task.pose.encoder.encoder.layer4[1].conv2.weight, state["layer4.1.conv2.weight"])


def _checkpoint_of(task: DepthPoseTask, path: Path, preset: str) -> Path:
    save_checkpoint({"config": preset_config(preset).to_dict(), "task": task.task_name, "stage": "2",
                     "models": {name: m.state_dict() for name, m in task.models().items()}}, path)
    return path


def test_a_checkpoint_of_the_same_preset_loads_every_key(tmp_path: Path, dlpe_task):
    source = DepthPoseTask(preset_config("dlpe"))
    path = _checkpoint_of(source, tmp_path / "stage2.pt", "dlpe")
    lines = initialise(dlpe_task, f"checkpoint:{path}")
    assert [line.split(": ")[-1].split(" keys")[0] for line in lines] == [
        f"all {len(source.depth.state_dict())}", f"all {len(source.pose.state_dict())}"]
    torch.testing.assert_close(dlpe_task.depth.encoder.encoder.conv1.weight, source.depth.encoder.encoder.conv1.weight)


def test_a_checkpoint_of_another_preset_asks_whether_it_was_trained_with_one(tmp_path: Path, dlpe_task):
    path = _checkpoint_of(DepthPoseTask(preset_config("baseline")), tmp_path / "baseline.pt", "baseline")
    with pytest.raises(InputError, match=r"baseline\.pt: depth weights do not fit .*was it trained with another preset\?"):
        initialise(dlpe_task, f"checkpoint:{path}")


class _WouldRunCode:
    """Unpickling this runs code: it creates the marker file (harmless, and visible)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').close()",))


def test_a_pickle_that_would_run_code_is_refused(tmp_path: Path, dlpe_task):
    marker = tmp_path / "code_ran"
    path = tmp_path / "evil.pt"
    torch.save({"format": "prism-checkpoint/1", "config": {}, "task": "depth_pose", "models": {},
                "payload": _WouldRunCode(marker)}, path)
    with pytest.raises(InputError, match=r"evil\.pt: refused: not a plain weights file"):
        initialise(dlpe_task, f"checkpoint:{path}")
    assert not marker.exists()
    # The file is what it claims: an unrestricted load would have run the code.
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_an_init_spec_without_a_known_kind_is_a_clear_error(dlpe_task):
    with pytest.raises(InputError, match=r"--init: 'mono:x': expected KIND:PATH"):
        initialise(dlpe_task, "mono:x")
    with pytest.raises(InputError, match=r"/nonexistent/folder: Monodepth2 weights folder not found"):
        initialise(dlpe_task, "monodepth2:/nonexistent/folder")


def test_init_record_of_a_monodepth2_folder_holds_the_sha256_of_its_four_files(tmp_path: Path):
    _monodepth2_folder(tmp_path / "mono_640x192")
    record = init_record(f"monodepth2:{tmp_path / 'mono_640x192'}")
    names = ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth")
    files = {str((tmp_path / "mono_640x192" / n).resolve()): n for n in names}
    assert record["spec"] == f"monodepth2:{tmp_path / 'mono_640x192'}" and set(record["files"]) == set(files)
    for path, digest in record["files"].items():
        assert digest == hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.mark.parametrize("kind", ["resnet", "checkpoint", "dexined"])
def test_init_record_of_one_file_holds_its_sha256(tmp_path: Path, kind: str):
    path = tmp_path / f"{kind}.pth"
    path.write_bytes(f"the weights of {kind}".encode())
    assert init_record(f"{kind}:{path}") == {
        "spec": f"{kind}:{path}", "files": {str(path.resolve()): hashlib.sha256(path.read_bytes()).hexdigest()}}


def test_init_record_of_random_weights_says_random():
    assert init_record(None) == {"spec": "random", "files": {}}
