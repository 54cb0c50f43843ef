"""Every command line with malformed input: one `error:` line naming the file or option, no
traceback, a non-zero exit (the contract of DESIGN.md: "a bad input gives one clear line naming
the file and the problem, and a non-zero exit").

The catalogue runs in-process with typer's CliRunner (what a user sees, without the seconds of
imports per run); a few cases also run the installed console scripts, to show the entry points
behave the same. Fixtures come from the project's own generators: the trainer's textured-plane
store and manifest (tests/train/fixtures.py), the analytic tube in each raw layout
(tests/pipeline/ingest_fixtures.py).
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest
import torch
import typer.main
from typer.testing import CliRunner

from prism.cli.data import app as data_app
from prism.cli.demo import app as demo_app
from prism.pipeline.store import Store
from prism.cli.eval import app as eval_app
from prism.cli.train import app as train_app
from tests.cli_errors import assert_one_error_line, assert_only_error_line
from tests.pipeline.ingest_fixtures import write_layout
from tests.train.fixtures import make_manifest, make_store

APPS = {"prism-data": data_app, "prism-train": train_app, "prism-eval": eval_app, "prism-demo": demo_app}
EVAL_COMMANDS = set(typer.main.get_command(eval_app).commands)
runner = CliRunner()


@dataclass(frozen=True)
class World:
    """Well-formed inputs, built once; each case breaks one thing in a copy under its tmp_path."""

    store: Path  # 1 clip x 6 frames, 64x64, rgb/edge/lum/depth/pose
    manifest: Path  # triplets of the store
    frames_manifest: Path
    raw: dict[str, Path]  # hyperkvasir, c3vd, endomapper layouts (1 clip, 3 frames)
    baseline_checkpoint: Path  # a real `--preset baseline` checkpoint (RGB-only networks)
    edgenet_checkpoint: Path  # a stage-1 (EdgeNet) checkpoint: another task altogether
    gt_tum: Path  # a trajectory with motion in every direction


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> World:
    base = tmp_path_factory.mktemp("world")
    store = make_store(base / "s.zarr", n_clips=1, n_frames=6, size=64)
    make_manifest(store, base / "m.json")
    make_manifest(store, base / "f.json", kind="frames")
    raw = {}
    # C3VD's calibration is for 1350x1080 frames: any 5:4 size is a scaled version of it.
    for layout, size in (("hyperkvasir", (96, 80)), ("c3vd", (100, 80)), ("endomapper", (96, 72))):
        raw[layout] = base / "raw" / layout
        write_layout(layout, raw[layout], clips=1, frames=3, size=size)
    baseline = base / "baseline.pt"
    edgenet = base / "edgenet.pt"
    _write_checkpoints(baseline, edgenet)
    gt = base / "gt.tum"
    gt.write_text("".join(f"{0.1 * i:.1f} {np.sin(i):.6f} {np.cos(0.7 * i):.6f} {0.3 * i:.6f} 0 0 0 1\n"
                          for i in range(10)))
    return World(store.path, base / "m.json", base / "f.json", raw, baseline, edgenet, gt)


def _write_checkpoints(baseline: Path, edgenet: Path) -> None:
    from prism.train.checkpoint import save_checkpoint
    from prism.train.presets import preset_config
    from prism.train.task import DepthPoseTask

    config = preset_config("baseline")
    task = DepthPoseTask(config, stage="2")
    save_checkpoint({"config": config.to_dict(), "task": task.task_name, "stage": "2", "step": 0, "epoch": 0,
                     "models": {name: m.state_dict() for name, m in task.models().items()}}, baseline)
    # Only the header matters to the commands that refuse it; EdgeNet's weights would be 140 MB.
    save_checkpoint({"config": preset_config("edgenet").to_dict(), "task": "edgenet", "stage": "1",
                     "models": {"edgenet": {}}}, edgenet)


# --- building broken inputs ---------------------------------------------------------------------


def put(tmp: Path, name: str, content: str | bytes) -> str:
    """Write `content` to tmp/name (folders created); returns the path as a string."""
    path = tmp / name
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return str(path)


def raw_copy(w: World, tmp: Path, layout: str) -> Path:
    target = tmp / f"raw_{layout}"
    shutil.copytree(w.raw[layout], target)
    return target


def broken_raw(layout: str, pattern: str, content: str | bytes) -> Callable[[World, Path], list[str]]:
    """argv of `ingest LAYOUT` on a copy of the raw layout whose first file matching `pattern` is replaced."""

    def build(w: World, tmp: Path) -> list[str]:
        root = raw_copy(w, tmp, layout)
        put(root, str(next(root.rglob(pattern)).relative_to(root)), content)
        return ["ingest", layout, "--root", str(root), "--out", str(tmp / "s.zarr"), "--workers", "1"]

    return build


def short_depth(w: World, tmp: Path) -> list[str]:
    root = raw_copy(w, tmp, "c3vd")
    cv2.imwrite(str(next(root.rglob("0001_depth.tiff"))), np.zeros((10, 10), np.uint16))
    return ["ingest", "c3vd", "--root", str(root), "--out", str(tmp / "s.zarr"), "--workers", "1"]


def edited_manifest(edit: Callable[[dict], None]) -> Callable[[World, Path], str]:
    """A copy of the world's manifest with `edit` applied to its JSON (store path made absolute)."""

    def build(w: World, tmp: Path) -> str:
        doc = json.loads(w.manifest.read_text())
        doc["store"] = str(w.store)
        edit(doc)
        return put(tmp, "edited.json", json.dumps(doc))

    return build


def _ghost_clip(doc: dict) -> None:
    doc["clips"]["ghost"] = dict(doc["clips"]["clip0"])
    doc["samples"].append(["ghost", 1])


def changed_store_manifest(w: World, tmp: Path) -> str:
    """A manifest sampled from a store whose clip was later re-ingested with another length."""
    store = make_store(tmp / "s.zarr", n_clips=1, n_frames=6, size=64)
    make_manifest(store, tmp / "m.json")
    make_store(tmp / "s.zarr", n_clips=1, n_frames=7, size=64)
    return str(tmp / "m.json")


def reingested_manifest(w: World, tmp: Path) -> str:
    """A manifest sampled from a 32 px store whose clip was later re-ingested at 24 px (maps rerun)."""
    store, manifest = tmp / "s.zarr", tmp / "m.json"
    for size, extra in (("32", []), ("24", ["--overwrite"])):
        for argv in (["ingest", "hyperkvasir", "--root", str(w.raw["hyperkvasir"]), "--out", str(store),
                      "--workers", "1", "--size", size, *extra], ["maps", "--store", str(store)]):
            assert runner.invoke(data_app, argv).exit_code == 0
        if size == "32":
            assert runner.invoke(data_app, ["sample", "--store", str(store), "--interval", "1", "--split", "all",
                                            "--out", str(manifest)]).exit_code == 0
    return str(manifest)


def maps_recomputed_manifest(w: World, tmp: Path) -> str:
    """A manifest whose clip's edge maps were then recomputed by another extractor."""
    store = make_store(tmp / "s.zarr", n_clips=1, n_frames=6, size=64)
    make_manifest(store, tmp / "m.json")
    writable = Store(store.path, "a")
    writer = writable.begin_array("clip0", "edge", (64, 64), np.uint8)
    for _ in range(6):
        writer.append(np.zeros((64, 64), np.uint8))
    writable.finish_array("clip0", "edge", writer, {"extractor": "dexined", "weights_sha256": "e" * 64})
    return str(tmp / "m.json")


def npy_folder(make: Callable[[int], np.ndarray], allow_pickle: bool = False):
    """A folder of 3 predictions NNNN.npy, one per ground-truth frame of the C3VD layout."""

    def build(tmp: Path) -> str:
        folder = tmp / "pred"
        folder.mkdir(parents=True, exist_ok=True)
        for i in range(3):
            np.save(folder / f"{i:04d}.npy", make(i), allow_pickle=allow_pickle)
        return str(folder)

    return build


def png16_folder(tmp: Path) -> str:
    """A folder of 3 16-bit PNG predictions (which need --png-scale to mean millimetres)."""
    folder = tmp / "pred"
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:04d}.png"), np.ones((80, 100), np.uint16))
    return str(folder)


def depth_argv(pred: Callable[[Path], str], *extra: str) -> Callable[[World, Path], list[str]]:
    return lambda w, tmp: ["depth", "--gt", str(w.raw["c3vd"] / "cecum_t1_a"), "--pred", pred(tmp), *extra]


TUM = "".join(f"{0.1 * i:.1f} {i} 0 0 0 0 0 1\n" for i in range(6))


def traj_argv(est: str, *extra: str) -> Callable[[World, Path], list[str]]:
    return lambda w, tmp: ["traj", "--gt", str(w.gt_tum), "--est", put(tmp, "est.tum", est), *extra]


def store_argv(command: str, *extra: str) -> Callable[[World, Path], list[str]]:
    return lambda w, tmp: [command, "--store", str(w.store), *extra]


def train_argv(*extra: str, manifest: Callable[[World, Path], str] | None = None):
    def build(w: World, tmp: Path) -> list[str]:
        path = manifest(w, tmp) if manifest else str(w.manifest)
        return ["--manifest", path, "--out", str(tmp / "run"), "--device", "cpu", "--workers", "0", *extra]

    return build


def resumed_from(w: World, tmp: Path, checkpoint: Path, preset: str) -> list[str]:
    """argv of `--resume` in a run folder whose last.pt is a copy of `checkpoint`."""
    (tmp / "run").mkdir()
    shutil.copy(checkpoint, tmp / "run" / "last.pt")
    return train_argv("--preset", preset, "--resume")(w, tmp)


def in_run_folder(holding: str, *extra: str) -> Callable[[World, Path], list[str]]:
    """argv of prism-train whose --out folder already holds a file named `holding`."""

    def build(w: World, tmp: Path) -> list[str]:
        put(tmp, f"run/{holding}", "run: {}\n")
        return train_argv(*extra)(w, tmp)

    return build


def run_argv(*extra: str, checkpoint: str = "baseline", manifest: Callable[[World, Path], str] | None = None):
    """argv of `prism-eval run`; checkpoint: baseline, edgenet, missing, or the bytes of a file to write."""

    def build(w: World, tmp: Path) -> list[str]:
        if checkpoint in ("baseline", "edgenet"):
            ckpt = str(w.baseline_checkpoint if checkpoint == "baseline" else w.edgenet_checkpoint)
        elif checkpoint == "missing":
            ckpt = str(tmp / "no.pt")
        else:
            ckpt = put(tmp, "weights.pt", checkpoint.encode())
        path = manifest(w, tmp) if manifest else str(w.manifest)
        return ["run", "--checkpoint", ckpt, "--manifest", path, "--out", str(tmp / "eval"), "--device", "cpu",
                *extra]

    return build


def ingest_c3vd(*extra: str) -> Callable[[World, Path], list[str]]:
    return lambda w, tmp: ["ingest", "c3vd", "--root", str(w.raw["c3vd"]), "--out", str(tmp / "s.zarr"), *extra]


def camera_yaml(text: str) -> Callable[[World, Path], list[str]]:
    return lambda w, tmp: ["ingest", "videos", "--root", str(tmp), "--camera", put(tmp, "camera.yaml", text)]


def config_yaml(text: str) -> Callable[[World, Path], list[str]]:
    return lambda w, tmp: train_argv("--config", put(tmp, "config.yaml", text))(w, tmp)


@dataclass(frozen=True)
class Case:
    """One bad input: `id` starts with the program (data-, train-, eval-, demo-) and, for
    prism-data and prism-eval, the command."""

    id: str
    argv: Callable[[World, Path], list[str]]
    expect: str | tuple[str, ...]  # fragment(s) of the error line: the file or option, and the problem

    @property
    def program(self) -> str:
        return "prism-" + self.id.split("-")[0]

    def param(self):
        marks = []
        command = self.id.split("-")[1]
        if self.program == "prism-eval" and command not in EVAL_COMMANDS:
            marks.append(pytest.mark.skip(reason=f"prism-eval has no {command!r} command yet"))
        return pytest.param(self, id=self.id, marks=marks)


PINHOLE = "model: pinhole\nwidth: {w}\nheight: 10\nfx: 1\nfy: 1\ncx: 1\ncy: 1\n"
EVIL_BYTES = b"\x80\x02cos\nsystem\n."  # a protocol-2 pickle naming os.system: never a weights file

CASES = [
    # prism-data synth
    Case("data-synth-unknown-layout", lambda w, t: ["synth", "nope", str(t / "o")], "unknown layout 'nope'"),
    Case("data-synth-bad-size", lambda w, t: ["synth", "c3vd", str(t / "o"), "--size", "12x"], "--size"),
    Case("data-synth-zero-clips", lambda w, t: ["synth", "c3vd", str(t / "o"), "--clips", "0"], "--clips"),
    Case("data-synth-frames-not-a-number", lambda w, t: ["synth", "c3vd", str(t / "o"), "--frames", "many"],
         "'--frames'"),
    Case("data-synth-negative-speed", lambda w, t: ["synth", "c3vd", str(t / "o"), "--speed", "-1"], "--speed"),
    Case("data-synth-out-is-a-file", lambda w, t: ["synth", "c3vd", put(t, "afile", "x")],
         "afile: exists and is not a folder"),
    # prism-data ingest: options
    Case("data-ingest-root-missing",
         lambda w, t: ["ingest", "c3vd", "--root", str(t / "nope"), "--out", str(t / "s.zarr")],
         "nope: no such folder"),
    Case("data-ingest-unknown-dataset", lambda w, t: ["ingest", "kitti"], "'kitti' is not one of"),
    Case("data-ingest-size-not-a-number", ingest_c3vd("--size", "big"), "'--size'"),
    Case("data-ingest-size-zero", ingest_c3vd("--size", "0"), "--size: expected a side"),
    Case("data-ingest-workers-negative", ingest_c3vd("--workers", "-2"),
         "--workers: expected 0 (one per core) or more, got -2"),
    Case("data-ingest-shard-out-of-range", ingest_c3vd("--shard", "3/2"), "--shard: '3/2'"),
    Case("data-ingest-shard-not-k-of-n", ingest_c3vd("--shard", "half"), "--shard: 'half'"),
    Case("data-ingest-max-frames-zero", ingest_c3vd("--max-frames", "0"), "--max-frames"),
    Case("data-ingest-target-fps-negative", ingest_c3vd("--target-fps", "-5"), "--target-fps"),
    Case("data-ingest-crop-unknown", ingest_c3vd("--crop", "diagonal"), "--crop"),
    Case("data-ingest-bbps-out-of-range",
         lambda w, t: ["ingest", "hyperkvasir", "--root", str(w.raw["hyperkvasir"]), "--out", str(t / "s.zarr"),
                       "--bbps", "7-9"], "--bbps: '7-9'"),
    Case("data-ingest-bbps-for-c3vd", ingest_c3vd("--bbps", "2-3"), "--bbps: applies to hyperkvasir only"),
    Case("data-ingest-video-list-missing",
         lambda w, t: ["ingest", "hyperkvasir", "--root", str(w.raw["hyperkvasir"]), "--out", str(t / "s.zarr"),
                       "--videos", str(t / "list.txt")], "list.txt: cannot read the video list"),
    Case("data-ingest-out-is-a-file",
         lambda w, t: ["ingest", "c3vd", "--root", str(w.raw["c3vd"]), "--out", put(t, "notastore", "x")],
         "notastore: exists and is not a folder"),
    Case("data-ingest-store-zarr-json-garbled",
         lambda w, t: ["ingest", "c3vd", "--root", str(w.raw["c3vd"]),
                       "--out", str(Path(put(t, "bad.zarr/zarr.json", "{oops")).parent)],
         "zarr.json: not a readable Zarr group"),
    # prism-data ingest: camera YAML
    Case("data-ingest-camera-missing",
         lambda w, t: ["ingest", "videos", "--root", str(t), "--camera", str(t / "cam.yaml")], "cam.yaml: cannot read"),
    Case("data-ingest-camera-malformed-yaml", camera_yaml("model: [unclosed\n  : :"),
         "camera.yaml: not valid YAML"),
    Case("data-ingest-camera-yaml-is-a-list", camera_yaml("- 1\n- 2\n"), "camera.yaml: expected a mapping"),
    Case("data-ingest-camera-missing-field", camera_yaml("model: pinhole\nwidth: 10\n"),
         "camera.yaml: missing field 'height'"),
    Case("data-ingest-camera-wrong-type", camera_yaml(PINHOLE.format(w="ten")),
         "camera.yaml: field 'width' must be a positive integer"),
    Case("data-ingest-camera-unknown-model", camera_yaml(PINHOLE.format(w=10).replace("pinhole", "fisheye62")),
         "unknown camera model 'fisheye62'"),
    Case("data-ingest-camera-principal-point-outside",
         camera_yaml(PINHOLE.format(w=10).replace("cx: 1\ncy: 1", "cx: 99999\ncy: -5000")),
         ("camera.yaml: the camera maps only 0.0% of the stored", "not a calibration of these frames")),
    Case("data-ingest-camera-focal-length-1e308", camera_yaml(PINHOLE.format(w=10).replace("fx: 1\n", "fx: 1e308\n")),
         ("camera.yaml: the camera gives no stored pinhole for --target source", "fx must be finite",
          "not a calibration of these frames")),
    Case("data-ingest-camera-focal-length-1e308-target-paper",
         lambda w, tmp: [*camera_yaml(PINHOLE.format(w=10).replace("fx: 1\n", "fx: 1e308\n"))(w, tmp),
                         "--target", "paper"],
         "camera.yaml: the camera maps only 0.0% of the stored"),
    Case("data-ingest-camera-k1-1e30", camera_yaml(PINHOLE.format(w=10) + "k1: 1e30\n"),
         "camera.yaml: the camera maps only 0.0% of the stored"),
    # prism-data ingest: malformed raw files (CSV, TUM-like pose text, TIFF, XML, JSON, video)
    Case("data-ingest-hyperkvasir-csv-malformed",
         broken_raw("hyperkvasir", "video-labels.csv", 'a,b\n"unterminated\n1,2,3,4\n'),
         "video-labels.csv: missing column(s)"),
    Case("data-ingest-hyperkvasir-csv-binary",
         broken_raw("hyperkvasir", "video-labels.csv", b"\xff\xfe\x00garbage\x00\x01"),
         "video-labels.csv: cannot read the label file"),
    Case("data-ingest-hyperkvasir-video-garbage", broken_raw("hyperkvasir", "*.avi", b"not a video" * 10),
         ".avi: cannot open as a video"),
    Case("data-ingest-c3vd-pose-too-few-values", broken_raw("c3vd", "pose.txt", "1,2,3\n4,5,6\n"),
         "pose.txt: line 1: 3 values, expected 16"),
    Case("data-ingest-c3vd-pose-not-numbers",
         broken_raw("c3vd", "pose.txt", ",".join(["abc"] * 16) + "\n"), "pose.txt: line 1: not 16 numbers"),
    Case("data-ingest-c3vd-depth-wrong-shape", short_depth, "0001_depth.tiff: 10x10 depth"),
    Case("data-ingest-endomapper-xml-malformed",
         broken_raw("endomapper", "*.xml", "<rig><camera><camera_model type="), "_geometrical.xml: not valid XML"),
    Case("data-ingest-endomapper-xml-no-camera",
         broken_raw("endomapper", "*.xml", "<rig><camera></camera></rig>"), "_geometrical.xml: no <camera_model>"),
    Case("data-ingest-endomapper-json-malformed",
         broken_raw("endomapper", "*_info.json", "{not json"), "_info.json: not valid JSON"),
    # prism-data maps
    Case("data-maps-store-missing", lambda w, t: ["maps", "--store", str(t / "none.zarr")],
         "none.zarr: no prism store here"),
    Case("data-maps-store-other-schema",
         lambda w, t: ["maps", "--store", str(Path(put(t, "o.zarr/zarr.json", json.dumps(
             {"zarr_format": 3, "node_type": "group", "attributes": {"schema": "x/1"}}))).parent)],
         "store schema 'x/1'"),
    Case("data-maps-edges-unknown", store_argv("maps", "--edges", "sobel"), "--edges: unknown extractor 'sobel'"),
    Case("data-maps-dexined-without-weights", store_argv("maps", "--edges", "dexined"),
         "--edges: dexined needs weights"),
    Case("data-maps-dexined-weights-missing",
         lambda w, t: store_argv("maps", "--edges", f"dexined:{t / 'none.pth'}")(w, t), "none.pth: weights file"),
    Case("data-maps-dexined-weights-garbage",
         lambda w, t: store_argv("maps", "--edges", "dexined:" + put(t, "g.pth", b"\x00\x01garbage"))(w, t),
         "g.pth: refused: not a plain weights file"),
    Case("data-maps-dexined-checkpoint-of-another-preset",
         lambda w, t: store_argv("maps", "--edges", f"dexined:{w.baseline_checkpoint}")(w, t),
         "baseline.pt: prism checkpoint without an 'edgenet' model"),
    Case("data-maps-lumnet-folder-without-weights", lambda w, t: store_argv("maps", "--lum", f"lumnet:{t}")(w, t),
         "lacks decompose_encoder.pth"),
    Case("data-maps-edge-output-unknown", store_argv("maps", "--edge-output", "max"), "--edge-output: 'max'"),
    Case("data-maps-batch-size-zero", store_argv("maps", "--batch-size", "0"), "'--batch-size'"),
    Case("data-maps-shard-zero-of-zero", store_argv("maps", "--shard", "0/0"), "--shard: '0/0'"),
    Case("data-maps-device-unknown",
         lambda w, t: store_argv("maps", "--edges", "dexined:" + put(t, "w.pth", b""), "--device", "tpu")(w, t),
         "--device: 'tpu'"),
    # prism-data stats
    Case("data-stats-store-missing", lambda w, t: ["stats", "--store", str(t / "none.zarr")],
         "none.zarr: no prism store here"),
    Case("data-stats-plot-not-png", lambda w, t: store_argv("stats", "--plot", str(t / "p.jpg"))(w, t),
         "p.jpg: the plot is written as PNG"),
    Case("data-stats-pairs-zero", store_argv("stats", "--pairs", "0"), "'--pairs'"),
    # prism-data sample
    Case("data-sample-no-interval", lambda w, t: store_argv("sample", "--out", str(t / "m.json"))(w, t),
         "--interval: is required"),
    Case("data-sample-interval-not-a-number", store_argv("sample", "--interval", "ten"), "--interval: 'ten'"),
    Case("data-sample-interval-zero", store_argv("sample", "--interval", "0"), "--interval: interval 0"),
    Case("data-sample-interval-auto-without-target", store_argv("sample", "--interval", "auto"),
         "needs --target-motion"),
    Case("data-sample-split-unknown", store_argv("sample", "--interval", "1", "--split", "holdout"),
         "--split: 'holdout'"),
    Case("data-sample-kind-unknown", store_argv("sample", "--interval", "1", "--kind", "pairs"),
         "--kind: 'pairs'"),
    Case("data-sample-scheme-unknown", store_argv("sample", "--interval", "1", "--scheme", "random"),
         "--scheme: 'random'"),
    Case("data-sample-modality-not-in-store",
         store_argv("sample", "--interval", "1", "--split", "all", "--modalities", "rgb,edge_label"),
         "no complete 'edge_label' array"),
    Case("data-sample-min-motion-without-stats",
         store_argv("sample", "--interval", "1", "--split", "all", "--min-motion", "2"), "--min-motion"),
    Case("data-sample-max-frames-zero", store_argv("sample", "--interval", "1", "--max-frames", "0"),
         "'--max-frames'"),
    Case("data-sample-out-is-a-folder",
         lambda w, t: store_argv("sample", "--interval", "1", "--split", "all", "--out", str(t))(w, t),
         "cannot be written"),
    Case("data-sample-out-under-a-file",
         lambda w, t: store_argv("sample", "--interval", "1", "--split", "all",
                                 "--out", put(t, "blocker", "x") + "/m.json")(w, t), "blocker/m.json"),
    # prism-data inspect
    Case("data-inspect-missing", lambda w, t: ["inspect", str(t / "nothing")], "nothing: neither a store"),
    Case("data-inspect-malformed-json", lambda w, t: ["inspect", put(t, "m.json", "{not json")],
         "m.json: is not valid JSON"),
    Case("data-inspect-json-list", lambda w, t: ["inspect", put(t, "m.json", "[1, 2]")],
         "m.json: holds a JSON list"),
    Case("data-inspect-manifest-schema",
         lambda w, t: ["inspect", edited_manifest(lambda d: d.update(schema="prism-manifest/9"))(w, t)],
         "schema 'prism-manifest/9'"),
    Case("data-inspect-manifest-frame-overflows-int64",
         lambda w, t: ["inspect", edited_manifest(lambda d: d["samples"].append(["clip0", 10**30]))(w, t)],
         ("edited.json", f"sample frame {10**30}", "leaves the clip's 6 frames")),
    Case("data-inspect-manifest-clips-missing", lambda w, t: ["inspect", edited_manifest(_ghost_clip)(w, t)],
         ("edited.json", "'ghost' are not in the store")),
    Case("data-inspect-manifest-store-changed", lambda w, t: ["inspect", maps_recomputed_manifest(w, t)],
         ("m.json", "edge maps: extractor none -> 'dexined'")),
    Case("data-inspect-store-zarr-json-garbled",
         lambda w, t: ["inspect", str(Path(put(t, "bad.zarr/zarr.json", "{oops")).parent)],
         "zarr.json: not a readable Zarr group"),
    # prism-data export
    Case("data-export-format-unknown",
         lambda w, t: store_argv("export", "--out", str(t / "e.h5"), "--format", "tiff")(w, t), "--format: 'tiff'"),
    Case("data-export-clip-missing",
         lambda w, t: store_argv("export", "--out", str(t / "e.h5"), "--clip", "ghost")(w, t), "['ghost']"),
    Case("data-export-store-missing",
         lambda w, t: ["export", "--store", str(t / "none.zarr"), "--out", str(t / "e.h5")],
         "none.zarr: no prism store"),
    Case("data-export-hdf5-out-is-a-folder", lambda w, t: store_argv("export", "--out", str(t))(w, t),
         "is a folder; --format hdf5 writes one file"),
    Case("data-export-out-under-a-file",
         lambda w, t: store_argv("export", "--out", put(t, "blocker", "x") + "/e.h5")(w, t), "blocker is a file"),
    Case("data-export-without-out", store_argv("export"), "Missing option '--out'"),
    # prism-train: manifest
    Case("train-manifest-missing", lambda w, t: ["--manifest", str(t / "none.json")],
         "none.json: does not exist"),
    Case("train-manifest-malformed-json", lambda w, t: ["--manifest", put(t, "m.json", '{"schema": ')],
         "m.json: is not valid JSON"),
    Case("train-manifest-schema",
         train_argv(manifest=edited_manifest(lambda d: d.update(schema="prism-manifest/9"))),
         "schema 'prism-manifest/9'"),
    Case("train-manifest-store-changed", train_argv(manifest=changed_store_manifest),
         "changed since the manifest was written"),
    Case("train-manifest-store-reingested-at-another-size", train_argv(manifest=reingested_manifest),
         ("m.json", "changed since the manifest was written", ": size 32x32 -> 24x24")),
    Case("train-manifest-clip-not-in-store", train_argv(manifest=edited_manifest(_ghost_clip)),
         "'ghost' are not in the store"),
    Case("train-manifest-sample-outside-clip",
         train_argv(manifest=edited_manifest(lambda d: d["samples"].append(["clip0", 99]))), "sample frame 99"),
    Case("train-manifest-K-not-3x3",
         train_argv(manifest=edited_manifest(lambda d: d["clips"]["clip0"].update(K=[[1, 2], [3, 4]]))),
         ".K must be a finite 3x3 matrix"),
    Case("train-manifest-frame-overflows-int64",
         train_argv(manifest=edited_manifest(lambda d: d["samples"].append(["clip0", 10**30]))),
         ("edited.json", f"sample frame {10**30}", "leaves the clip's 6 frames")),
    Case("train-manifest-negative-fps",
         train_argv(manifest=edited_manifest(lambda d: d["clips"]["clip0"].update(fps=-1))),
         ("edited.json", "clips['clip0'].fps is -1", "expected a positive frame rate")),
    Case("train-manifest-n-frames-beyond-the-store",
         train_argv(manifest=edited_manifest(lambda d: d["clips"]["clip0"].update(n_frames=100000))),
         ("edited.json", "clips['clip0'].n_frames is 100000", "has 6 frames in the store")),
    Case("train-manifest-frames-for-stage-2",
         train_argv("--preset", "baseline", manifest=lambda w, t: str(w.frames_manifest)),
         "stage 2 needs a triplets manifest"),
    # prism-train: config and options
    Case("train-config-malformed-yaml", config_yaml("optim: [lr\n"), "config.yaml: not valid YAML"),
    Case("train-config-unknown-key", config_yaml("optim:\n  learning_rate: 1\n"),
         "unknown key optim.learning_rate"),
    Case("train-config-wrong-type", config_yaml("optim:\n  lr: fast\n"), "lr: expected a number"),
    Case("train-config-not-a-mapping", config_yaml("- 1\n"), "config.yaml: expected a mapping"),
    Case("train-config-missing", lambda w, t: train_argv("--config", str(t / "none.yaml"))(w, t),
         "none.yaml: config file not found"),
    Case("train-preset-unknown", train_argv("--preset", "best"), "--preset: unknown preset 'best'"),
    Case("train-stage-unknown", train_argv("--stage", "7"), "run.stage"),
    Case("train-epochs-negative", train_argv("--epochs", "-1"), "optim.epochs"),
    Case("train-lr-not-a-number", train_argv("--lr", "fast"), "'--lr'"),
    Case("train-size-not-multiple-of-32", train_argv("--size", "50"), "data.size must be a multiple of 32"),
    Case("train-edge-loss-unknown", train_argv("--edge-loss", "always"), "loss.edge_loss"),
    Case("train-device-unknown", train_argv("--device", "tpu"), "--device: 'tpu' is not a device"),
    Case("train-out-is-a-file", lambda w, t: train_argv("--out", put(t, "runfile", "x"))(w, t),
         "runfile: exists and is not a folder"),
    Case("train-edge-loss-none-with-stage-3", train_argv("--preset", "dlpl", "--stage", "all", "--edge-loss", "none"),
         ("--edge-loss", "loss.edge_loss none with run.stage all")),
    Case("train-out-holds-another-run", in_run_folder("config.yaml"),
         ("run: already holds a run", "--resume", "--overwrite")),
    Case("train-overwrite-with-resume", in_run_folder("config.yaml", "--resume", "--overwrite"),
         "--overwrite: cannot be combined with --resume"),
    Case("train-overwrite-of-a-folder-without-config-yaml", in_run_folder("notes.txt", "--overwrite"),
         "--overwrite empties run folders only, and this one holds no config.yaml"),
    Case("train-lr-infinite", train_argv("--lr", "inf"), ("'--lr'", "expected a finite number, got inf")),
    Case("train-supervised-weight-nan", train_argv("--supervised-weight", "nan"),
         ("'--supervised-weight'", "expected a finite number, got nan")),
    Case("train-config-lr-nan", config_yaml("optim:\n  lr: .nan\n"), "expected a finite number, got nan"),
    Case("train-val-manifest-missing",
         lambda w, t: train_argv("--val-manifest", str(t / "val.json"))(w, t), "val.json: does not exist"),
    # prism-train: weights
    Case("train-init-kind-unknown", train_argv("--preset", "baseline", "--init", "magic:x"),
         "--init: 'magic:x'"),
    Case("train-init-checkpoint-of-another-preset",
         lambda w, t: train_argv("--preset", "dlpe", "--init", f"checkpoint:{w.baseline_checkpoint}")(w, t),
         "baseline.pt: depth weights do not fit this preset's network"),
    Case("train-resume-without-last", train_argv("--preset", "baseline", "--resume"),
         "nothing to resume"),
    Case("train-resume-checkpoint-of-another-preset", lambda w, t: resumed_from(w, t, w.baseline_checkpoint, "dlpe"),
         "run/last.pt: was written by a run with another model or stage"),
    # prism-eval traj (TUM / KITTI text)
    Case("eval-traj-gt-is-a-folder", lambda w, t: ["traj", "--gt", str(t), "--est", str(w.gt_tum)],
         "is a folder; expected a TUM or KITTI trajectory file"),
    Case("eval-traj-file-missing", lambda w, t: ["traj", "--gt", str(w.gt_tum), "--est", str(t / "e.tum")],
         "e.tum: file not found"),
    Case("eval-traj-tum-not-numbers", traj_argv(TUM.replace("0 0 0 1", "a b c d", 1)),
         "est.tum:1: expected 8 numbers"),
    Case("eval-traj-unknown-columns", traj_argv("0 1 2\n1 2 3\n"), "est.tum:1: cannot tell the trajectory format"),
    Case("eval-traj-ragged-line", traj_argv(TUM + "1 2 3\n"), "est.tum:7: expected 8 numbers"),
    Case("eval-traj-kitti-against-tum", traj_argv("1 0 0 0 0 1 0 0 0 0 1 0\n" * 6),
         "is a KITTI file but"),
    Case("eval-traj-zero-quaternion", traj_argv(TUM.replace("0 0 0 1", "0 0 0 0")),
         "est.tum:1: expected a unit quaternion"),
    Case("eval-traj-empty", traj_argv(""), "est.tum: no poses"),
    Case("eval-traj-no-common-timestamps",
         traj_argv("".join(f"{100 + i} {i} 0 0 0 0 0 1\n" for i in range(6))), "no timestamp is within"),
    Case("eval-traj-delta-zero", lambda w, t: ["traj", "--gt", str(w.gt_tum), "--est", str(w.gt_tum), "--delta", "0"],
         "--delta"),
    Case("eval-traj-format-unknown",
         lambda w, t: ["traj", "--gt", str(w.gt_tum), "--est", str(w.gt_tum), "--format", "euroc"], "'--format'"),
    # prism-eval depth (arrays of the wrong shape or kind)
    Case("eval-depth-folder-missing", depth_argv(lambda t: str(t / "pd")), "pd: prediction folder not found"),
    Case("eval-depth-scaling-unknown", depth_argv(lambda t: str(t), "--scaling", "big"), "--scaling"),
    Case("eval-depth-wrong-shape", depth_argv(npy_folder(lambda i: np.ones((5, 5), np.float32))),
         "0000.npy: shape (5, 5) differs"),
    Case("eval-depth-three-dimensional", depth_argv(npy_folder(lambda i: np.ones((2, 80, 100), np.float32))),
         "0000.npy: expected a numeric (H, W) depth map"),
    Case("eval-depth-pickled-npy",
         depth_argv(npy_folder(lambda i: np.array([{"a": 1}], dtype=object), allow_pickle=True)),
         "0000.npy: not a NumPy .npy array"),
    Case("eval-depth-png-without-scale", depth_argv(png16_folder), "--png-scale"),
    Case("eval-depth-range-inverted",
         depth_argv(lambda t: str(t), "--min-depth", "10", "--max-depth", "1"), "min_depth < max_depth"),
    # prism-eval run / predict / compare (checkpoints and manifests)
    Case("eval-run-checkpoint-missing", run_argv(checkpoint="missing"), ("no.pt: ", "not found")),
    Case("eval-run-checkpoint-garbage", run_argv(checkpoint="garbage bytes"), "weights.pt: refused"),
    Case("eval-run-checkpoint-of-another-task", run_argv(checkpoint="edgenet"),
         "edgenet.pt: is a 'edgenet' checkpoint"),
    Case("eval-run-manifest-malformed", run_argv(manifest=lambda w, t: put(t, "m.json", "{")),
         "m.json: is not valid JSON"),
    Case("eval-run-manifest-maps-recomputed", run_argv(manifest=maps_recomputed_manifest),
         ("m.json", "clip clip0: edge maps: extractor none -> 'dexined'")),
    Case("eval-run-manifest-store-changed", run_argv(manifest=changed_store_manifest),
         "changed since the manifest was written"),
    Case("eval-run-device-unknown", run_argv("--device", "tpu"), "--device"),
    Case("eval-run-batch-size-zero", run_argv("--batch-size", "0"), "--batch-size"),
    Case("eval-predict-no-source",
         lambda w, t: ["predict", "--checkpoint", str(w.baseline_checkpoint), "--out", str(t / "p")],
         "give exactly one of --video"),
    Case("eval-predict-store-without-clip",
         lambda w, t: ["predict", "--checkpoint", str(w.baseline_checkpoint), "--out", str(t / "p"),
                       "--store", str(w.store)], "--clip"),
    Case("eval-predict-clip-outside-the-store",
         lambda w, t: ["predict", "--checkpoint", str(w.baseline_checkpoint), "--out", str(t / "p"),
                       "--store", str(w.store), "--clip", "../../other.zarr/clips/X"],
         ("--clip", "is not a clip of")),
    Case("eval-run-max-depth-nan", run_argv("--max-depth", "nan"), ("'--max-depth'", "expected a finite number")),
    Case("eval-predict-video-garbage",
         lambda w, t: ["predict", "--checkpoint", str(w.baseline_checkpoint), "--out", str(t / "p"), "--device", "cpu",
                       "--video", put(t, "v.avi", b"nonsense")], "v.avi: cannot open as a video"),
    Case("eval-compare-run-missing", lambda w, t: ["compare", str(t / "run1"), str(t / "run2")],
         "run1: has no metrics.json"),
    Case("eval-compare-metrics-malformed",
         lambda w, t: ["compare", str(Path(put(t, "a/metrics.json", "{")).parent),
                       str(Path(put(t, "b/metrics.json", "{}")).parent)], "metrics.json: cannot be read as JSON"),
    # prism-demo
    Case("demo-workdir-is-a-file", lambda w, t: ["--workdir", put(t, "demofile", "x"), "--quick"],
         "demofile: exists and is not a folder"),
    Case("demo-unknown-option", lambda w, t: ["--bogus"], "No such option: --bogus"),
]


@pytest.mark.parametrize("case", [c.param() for c in CASES])
def test_bad_input_gives_one_error_line_and_a_nonzero_exit(case: Case, world: World, tmp_path: Path):
    argv = case.argv(world, tmp_path)
    result = runner.invoke(APPS[case.program], argv, prog_name=case.program)
    assert_one_error_line(result, case.expect)


def test_the_catalogue_covers_every_command():
    ids = {c.id for c in CASES}
    assert len(ids) == len(CASES), "case ids must be unique"
    commands = {f"data-{name}" for name in typer.main.get_command(data_app).commands}
    commands |= {f"eval-{name}" for name in EVAL_COMMANDS} | {"train", "demo"}
    uncovered = sorted(c for c in commands if not any(i.startswith(c + "-") for i in ids))
    assert not uncovered, f"commands without a bad-input case: {uncovered}"


# --- numbers that are not numbers (issue 16, section 9) ---------------------------------------------

#: The positional arguments each prism-data command needs before its options are looked at.
DATA_POSITIONALS = {"synth": lambda tmp: ["c3vd", str(tmp / "out")], "ingest": lambda tmp: ["c3vd"],
                    "inspect": lambda tmp: [str(tmp)]}


def _data_float_options() -> list[tuple[str, str]]:
    """(command, option) for every float option of prism-data, from the command tree itself,
    so that an option added later is checked too."""
    found = []
    for name, command in sorted(typer.main.get_command(data_app).commands.items()):
        for param in command.params:
            # typer describes each parameter's Python annotation (Optional[float] as float)
            if getattr(getattr(param, "type_descriptor", None), "annotation", None) is float:
                found.append((name, param.opts[0]))
    return found


def test_prism_data_has_the_float_options_checked_below():
    assert {("synth", "--speed"), ("ingest", "--target-fps"), ("sample", "--min-motion"),
            ("sample", "--target-motion"), ("stats", "--target-motion")} <= set(_data_float_options())


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e309"])
@pytest.mark.parametrize("command, option", _data_float_options())
def test_every_float_option_of_prism_data_refuses_non_finite_values(command, option, value, tmp_path):
    """`prism-data synth --speed inf`, `ingest --target-fps nan`, `sample --min-motion inf`, ...:
    one usage-error line naming the option, exit 2, before anything is read or written."""
    argv = [command, *DATA_POSITIONALS.get(command, lambda t: [])(tmp_path), option, value]
    result = runner.invoke(data_app, argv, prog_name="prism-data")
    shown = "inf" if value == "1e309" else value  # float("1e309") is inf
    line = assert_only_error_line(result, f"Invalid value for '{option}'")
    # An option bounded below (--min-motion, min=0) refuses nan and -inf by its bound first.
    assert (f"expected a finite number, got {shown}" in line
            or "greater than or equal to" in line and value in ("nan", "-inf")), line
    assert not any(tmp_path.iterdir())


def test_ingest_threads_refuses_a_negative_count(tmp_path):
    result = runner.invoke(data_app, ["ingest", "c3vd", "--out", str(tmp_path / "s.zarr"), "--threads", "-1"],
                           prog_name="prism-data")
    assert_only_error_line(result, "Invalid value for '--threads'", "greater than or equal to 0")
    assert not (tmp_path / "s.zarr").exists()


# --- the installed console scripts ----------------------------------------------------------------


SCRIPT_CASES = [
    pytest.param("prism-data", ["ingest", "kitti"], "'kitti' is not one of", id="prism-data-usage-error"),
    pytest.param("prism-eval", "traj-ragged", "est.tum:7: expected 8 numbers", id="prism-eval-malformed-tum"),
    pytest.param("prism-train", "config", "unknown key optim.learning_rate", id="prism-train-unknown-config-key"),
]


@pytest.mark.parametrize("program, argv, expect", SCRIPT_CASES)
def test_console_scripts_report_the_same_single_line(program, argv, expect, world: World, tmp_path: Path):
    script = shutil.which(program)
    if script is None:
        pytest.skip(f"the {program} console script is not installed (pip install -e .)")
    if argv == "traj-ragged":
        argv = traj_argv(TUM + "1 2 3\n")(world, tmp_path)
    elif argv == "config":
        argv = config_yaml("optim:\n  learning_rate: 1\n")(world, tmp_path)
    done = subprocess.run([script, *argv], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    in_process = runner.invoke(APPS[program], argv, prog_name=program)
    assert in_process.exit_code == done.returncode
    assert assert_one_error_line(in_process, expect) == lines[0]


# --- pickles that would run code ------------------------------------------------------------------


class _Payload:
    """Unpickling this calls open(marker, "w"): harmless, and visible if it ever runs."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def malicious(tmp_path: Path) -> tuple[Path, Path]:
    """A torch.save file whose unpickling would create `marker`; returns (file, marker)."""
    marker = tmp_path / "PAYLOAD_RAN"
    path = tmp_path / "weights.pth"
    torch.save({"state_dict": {"w": torch.zeros(2)}, "extra": _Payload(marker)}, path)
    return path, marker


def test_the_malicious_file_does_run_code_when_unpickled_unsafely(malicious):
    # Proof that the test below means something: a plain unpickling runs the payload.
    path, marker = malicious
    torch.load(path, weights_only=False)
    assert marker.exists()


def _resume_from(w: World, tmp: Path, weights: Path) -> tuple[list[str], Path]:
    return resumed_from(w, tmp, weights, "baseline"), tmp / "run" / "last.pt"


@pytest.mark.parametrize("program, make_argv", [
    pytest.param("prism-train",
                 lambda w, t, f: (train_argv("--preset", "baseline", "--init", f"checkpoint:{f}")(w, t), f),
                 id="train-init-checkpoint"),
    pytest.param("prism-train", _resume_from, id="train-resume-last"),
    pytest.param("prism-data", lambda w, t, f: (store_argv("maps", "--edges", f"dexined:{f}")(w, t), f),
                 id="maps-dexined"),
    pytest.param("prism-eval", lambda w, t, f: (["run", "--checkpoint", str(f), "--manifest", str(w.manifest),
                                                 "--out", str(t / "eval"), "--device", "cpu"], f),
                 id="eval-run-checkpoint",
                 marks=pytest.mark.skipif("run" not in EVAL_COMMANDS, reason="prism-eval run is not there yet")),
    pytest.param("prism-eval", lambda w, t, f: (["predict", "--checkpoint", str(f), "--store", str(w.store),
                                                 "--clip", "clip0", "--out", str(t / "p"), "--device", "cpu"], f),
                 id="eval-predict-checkpoint",
                 marks=pytest.mark.skipif("predict" not in EVAL_COMMANDS, reason="prism-eval predict is not there yet")),
])
def test_a_pickle_that_would_run_code_is_refused_without_running_it(program, make_argv, malicious, world, tmp_path):
    path, marker = malicious
    argv, named = make_argv(world, tmp_path, path)
    result = runner.invoke(APPS[program], argv, prog_name=program)
    line = assert_one_error_line(result, f"{named}: refused")
    assert "weights" in line
    assert not marker.exists(), "the pickle's payload ran"


def test_a_plain_pickle_is_refused_as_weights(tmp_path: Path, world: World):
    # Not a torch.save zip: a bare pickle stream naming os.system (never called: refused first).
    path = Path(put(tmp_path, "plain.pkl", EVIL_BYTES))
    with pytest.raises(pickle.UnpicklingError):
        torch.load(path, weights_only=True)
    result = runner.invoke(data_app, store_argv("maps", "--edges", f"dexined:{path}")(world, tmp_path))
    assert "refused" in assert_one_error_line(result, "plain.pkl")
