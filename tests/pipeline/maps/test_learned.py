"""Learned extractors: maps equal the networks' own outputs, provenance is recorded, reruns skip,
other weights need --overwrite, prism checkpoints load, and pickles that would run code are refused."""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from prism.cli.data import app
from prism.pipeline.maps.learned import DEXINED_EXTRACTOR, LUMNET_EXTRACTOR, dexined_extractor, lumnet_maps
from prism.pipeline.maps.run import MapsRequest, run_maps
from prism.pipeline.store import Store
from prism.train.checkpoint import save_checkpoint
from prism.models.dexined import EdgeNet
from prism.models.lumnet import LumNet

SIZE = 64  # a multiple of 16 and 32: neither network pads, so a direct call sees the same input
N_FRAMES = 3
BATCH = 2


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One intra-op thread: on two shared cores, two OpenMP threads wait on each other for
    seconds per forward pass whenever another process holds a core (measured 20-40x slower)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _seeded(build, seed: int):
    """A freshly initialised network whose random weights come from `seed` only."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build().eval()


@dataclass(frozen=True)
class Weights:
    official: Path     # DexiNed state dict with DataParallel's prefix, as released checkpoints are
    checkpoint: Path   # prism-checkpoint/1 holding another EdgeNet
    lumnet: Path       # folder of decompose_encoder.pth + decompose.pth
    edge_a: EdgeNet
    edge_b: EdgeNet
    lum: LumNet


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Weights:
    folder = tmp_path_factory.mktemp("weights")
    edge_a, edge_b, lum = _seeded(EdgeNet, 0), _seeded(EdgeNet, 1), _seeded(LumNet, 2)
    with torch.no_grad():
        # At its initial scale the shading head's output is 0.5 +- 0.002 (one uint8 step): widen
        # it so the comparison below sees a map with structure.
        lum.decoder.decoder[13].weight.mul_(30.0)
    official = folder / "10_model.pth"
    torch.save({f"module.{k}": v for k, v in edge_a.dexined.state_dict().items()}, official)
    checkpoint = folder / "edgenet_best.pth"
    save_checkpoint({"config": {}, "task": "edgenet", "models": {"edgenet": edge_b.state_dict()}}, checkpoint)
    shades = folder / "shades"
    shades.mkdir()
    torch.save(lum.encoder.state_dict(), shades / "decompose_encoder.pth")
    torch.save(lum.decoder.state_dict(), shades / "decompose.pth")
    return Weights(official, checkpoint, shades, edge_a, edge_b, lum)


def _store(path: Path) -> Path:
    store = Store(path, mode="a")
    rng = np.random.default_rng(0)
    valid = np.zeros((SIZE, SIZE), np.uint8)
    valid[3:-3, 5:-5] = 1
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    writer = store.begin_clip("clip0", {"K": np.eye(3), "source_hash": "0"})
    rgb = writer.frame_array("rgb", (SIZE, SIZE, 3), np.uint8)
    for i in range(N_FRAMES):
        shading = 1.0 / (1.0 + ((xx - 20 - 4 * i) ** 2 + (yy - 30) ** 2) / 400.0)
        frame = shading[..., None] * np.array([230.0, 120.0, 100.0]) + rng.normal(0, 8, (SIZE, SIZE, 3))
        rgb.append(np.clip(frame, 0, 255).astype(np.uint8) * valid[..., None])
    writer.static_array("valid", valid)
    writer.finish()
    return path


def _expected(frames: np.ndarray, valid: np.ndarray, fn) -> np.ndarray:
    """What the store should hold: the network's map per batch, masked, at 1/255 steps."""
    maps = np.concatenate([fn(frames[i : i + BATCH]) for i in range(0, len(frames), BATCH)])
    return np.round(np.clip(maps, 0, 1) * 255).astype(np.uint8) * (valid > 0)


def _edge_map(net: EdgeNet, frames: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        images = torch.from_numpy(frames).permute(0, 3, 1, 2)
        return net.edge_map(images, output="mean")[:, 0].numpy()


def _shading(net: LumNet, frames: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        images = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
        return net(images).shading[:, 0].numpy()


def _maps(store: Path, *args: str):
    return CliRunner().invoke(app, ["maps", "--store", str(store), "--batch-size", str(BATCH), *args])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_learned_maps_equal_the_networks_and_record_their_weights(tmp_path: Path, weights: Weights):
    path = _store(tmp_path / "s.zarr")
    result = _maps(path, "--edges", f"dexined:{weights.official}", "--lum", f"lumnet:{weights.lumnet}")
    assert result.exit_code == 0, result.output
    clip = Store(path).clip("clip0")
    frames, valid = clip.read("rgb"), clip.read("valid")
    edge, lum = clip.read("edge"), clip.read("lum")

    expected_edge = _expected(frames, valid, lambda f: _edge_map(weights.edge_a, f))
    expected_lum = _expected(frames, valid, lambda f: _shading(weights.lum, f))
    assert len(np.unique(expected_edge)) > 20 and len(np.unique(expected_lum)) > 20  # not a trivial map
    np.testing.assert_array_equal(edge, expected_edge)
    np.testing.assert_array_equal(lum, expected_lum)

    edge_info, lum_info = clip.attrs["arrays"]["edge"], clip.attrs["arrays"]["lum"]
    assert edge_info["extractor"] == DEXINED_EXTRACTOR and edge_info["learned"] is True
    assert edge_info["weights_sha256"] == _sha256(weights.official)
    assert edge_info["weights_format"] == "official DexiNed state dict"
    assert edge_info["output"] == "mean" and "min-max" in edge_info["convention"]
    assert edge_info["precision"] == "fp32" and edge_info["device"] == "cpu"
    assert lum_info["extractor"] == LUMNET_EXTRACTOR and lum_info["output"] == "shading"
    names = ("decompose.pth", "decompose_encoder.pth")
    assert lum_info["weights_files"] == {n: _sha256(weights.lumnet / n) for n in names}
    assert Path(lum_info["weights"]) == weights.lumnet.resolve()


def test_rerun_skips_and_other_weights_need_overwrite(tmp_path: Path, weights: Weights):
    path = _store(tmp_path / "s.zarr")
    request = MapsRequest(edges=f"dexined:{weights.official}", lum=f"lumnet:{weights.lumnet / 'decompose.pth'}",
                          batch_size=BATCH)
    assert run_maps(path, request, ["clip0"])[0].written == ["edge", "lum"]
    again = run_maps(path, request, ["clip0"])[0]
    assert again.skipped == ["edge", "lum"] and not again.written
    before = Store(path).clip("clip0").read("edge")

    refused = _maps(path, "--edges", f"dexined:{weights.checkpoint}", "--lum", "none")
    assert refused.exit_code == 1
    assert "--overwrite" in refused.output
    clip = Store(path).clip("clip0")
    assert clip.attrs["arrays"]["edge"]["weights_sha256"] == _sha256(weights.official)
    np.testing.assert_array_equal(clip.read("edge"), before)

    replaced = _maps(path, "--edges", f"dexined:{weights.checkpoint}", "--lum", "none", "--overwrite")
    assert replaced.exit_code == 0, replaced.output
    clip = Store(path).clip("clip0")
    info = clip.attrs["arrays"]["edge"]
    assert info["weights_format"] == "prism checkpoint" and info["weights_sha256"] == _sha256(weights.checkpoint)
    expected = _expected(clip.read("rgb"), clip.read("valid"), lambda f: _edge_map(weights.edge_b, f))
    np.testing.assert_array_equal(clip.read("edge"), expected)
    assert not np.array_equal(expected, before)  # the two weight files really differ


@dataclass
class NotWeights:
    note: str


class OpensAFile:
    """Unpickling this would call open(marker, "w"): harmless, but proof that code ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("kind", ["plain pickle with code", "torch.save of a class instance"])
def test_pickles_that_are_not_weights_are_refused_without_running(tmp_path: Path, kind: str):
    path = _store(tmp_path / "s.zarr")
    marker = tmp_path / "code-ran"
    bad = tmp_path / "evil.pth"
    if kind == "plain pickle with code":
        bad.write_bytes(pickle.dumps({"block_1.conv1.weight": OpensAFile(marker)}))
    else:
        torch.save({"block_1.conv1.weight": NotWeights("hello")}, bad)
    result = _maps(path, "--edges", f"dexined:{bad}", "--lum", "none")
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "refused: not a plain weights file" in lines[0] and str(bad) in lines[0]
    assert not marker.exists()
    assert not Store(path).clip("clip0").has("edge")


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_lumnet_refuses_a_pickle_with_code_too(tmp_path: Path, weights: Weights):
    path = _store(tmp_path / "s.zarr")
    marker = tmp_path / "code-ran"
    folder = tmp_path / "shades"
    folder.mkdir()
    (folder / "decompose_encoder.pth").write_bytes(pickle.dumps(OpensAFile(marker)))
    (folder / "decompose.pth").write_bytes((weights.lumnet / "decompose.pth").read_bytes())
    result = _maps(path, "--edges", "none", "--lum", f"lumnet:{folder}")
    assert result.exit_code == 2 and "refused: not a plain weights file" in result.output
    assert not marker.exists()


@pytest.mark.parametrize(
    "spec, message",
    [
        ("--edges=dexined:{lumnet}/decompose.pth", "keys of DexiNed (its first keys: decoder.0.conv.conv.weight"),
        ("--edges=dexined:{lumnet}", "is a folder"),
        ("--lum=lumnet:{official}", "expected the folder of decompose_encoder.pth and decompose.pth"),
        ("--edges=dexined:{text}", "it is not a torch.save file"),
    ],
)
def test_wrong_weights_give_one_clear_line(tmp_path: Path, weights: Weights, spec: str, message: str):
    path = _store(tmp_path / "s.zarr")
    text = tmp_path / "notes.pth"
    text.write_text("not weights\n")
    option = spec.format(lumnet=weights.lumnet, official=weights.official, text=text)
    others = ["--lum", "none"] if option.startswith("--edges") else ["--edges", "none"]
    result = _maps(path, option, *others)
    assert result.exit_code == 2
    assert message in result.output


def test_lumnet_folder_lacking_a_file_and_missing_cuda_are_named(tmp_path: Path, weights: Weights):
    path = _store(tmp_path / "s.zarr")
    half = tmp_path / "half"
    half.mkdir()
    (half / "decompose.pth").write_bytes((weights.lumnet / "decompose.pth").read_bytes())
    result = _maps(path, "--edges", "none", "--lum", f"lumnet:{half}")
    assert result.exit_code == 2 and "lacks decompose_encoder.pth" in result.output
    if not torch.cuda.is_available():
        result = _maps(path, "--edges", f"dexined:{weights.official}", "--lum", "none", "--device", "cuda")
        assert result.exit_code == 2 and "no CUDA device is available" in result.output


@pytest.mark.parametrize("h, w, padded_h, padded_w", [(70, 90, 96, 96), (20, 40, 64, 64)])
def test_lumnet_pads_sides_to_multiples_of_32_and_at_least_64_by_edge_replication(
    weights: Weights, h: int, w: int, padded_h: int, padded_w: int
):
    frames = np.random.default_rng(3).integers(0, 256, (2, h, w, 3), dtype=np.uint8)
    maps = lumnet_maps(weights.lum, frames, torch.device("cpu"), "fp32")
    assert maps.shape == (2, h, w) and maps.dtype == np.float32
    padded = np.pad(frames, ((0, 0), (0, padded_h - h), (0, padded_w - w), (0, 0)), mode="edge")
    np.testing.assert_allclose(maps, _shading(weights.lum, padded)[:, :h, :w], atol=1e-6)


def test_bf16_autocast_gives_maps_close_to_fp32_and_is_recorded(tmp_path: Path, weights: Weights):
    clip = Store(_store(tmp_path / "s.zarr")).clip("clip0")
    frames, valid = clip.read("rgb", slice(0, 2)), clip.read("valid")
    full = dexined_extractor(weights.official, "cpu", "mean", "x", precision="fp32")
    half = dexined_extractor(weights.official, "cpu", "mean", "x", precision="bf16")
    assert half.info["precision"] == "bf16" and full.info["precision"] == "fp32"
    a, b = full(frames, valid), half(frames, valid)
    assert b.dtype == np.float32 and b.shape == a.shape
    assert np.abs(a - b).mean() <= 0.03  # measured 0.014 (bf16 keeps 8 bits of mantissa)
