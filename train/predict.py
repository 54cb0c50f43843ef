"""`prism-eval predict`: run a trained model on new data that has no ground truth.

Sources: a clip of a store (`--store STORE --clip ID`), a raw video (`--video FILE
[--camera CAMERA.yaml]`) or a folder of images (`--images DIR`, in the numeric order of the
file names). A video or an image folder goes through exactly what `prism-data ingest` does
(centre-square crop, undistortion with the camera when given, area-resize to the stored size,
valid mask from the clip's own frames) into a temporary store, and the maps the checkpoint's
config takes (edge, lum) are computed as `prism-data maps` does, by default with the extractor
that made the checkpoint's training maps (its record, prism.train.map_record: classical, or
DexiNed / LumNet from the recorded weights, checked by sha256); then the stored clip is
predicted. Maps of another kind than the training maps (a stored clip's, or a given
`--edges` / `--lum`) are refused unless `--allow-other-maps`, which predict.json records.

Output folder:

    OUT/depth/NNNN.png        16-bit depth (--depth-format png16, the default): value =
                              round(depth / max_depth * 65535), so depth = value * max_depth / 65535
                              (max_depth = the checkpoint's model.max_depth, 100 by default: the
                              C3VD encoding). Depth is in the network's units (self-supervised:
                              arbitrary scale, about 1 unit = 1 mm only after median scaling).
    OUT/depth/NNNN.npy        instead, with --depth-format npy: float32 (H, W) depth in the same
                              network units, unquantised, for other tools
                              `prism-eval depth --gt GT --pred OUT` reads either, the scale from
                              predict.json (no --png-scale needed).
    OUT/depth_color/NNNN.png  the same depth coloured pixel for pixel, with a colour bar in the
                              network's units (prism.pipeline.plotting's convention: depth,
                              bright = near, grey outside the valid mask); one scale for the
                              clip, from its first batch (2nd-98th percentile)
    OUT/valid.png             the valid mask (255 = scene)
    OUT/poses_relative.tum    line k (k >= 1): timestamp of frame k, the pose of camera k in
                              camera k-1's frame, P_{k-1}^-1 P_k = inv(T_{k-1 -> k})
    OUT/trajectory.tum        chained camera-to-world poses, starting at identity
    OUT/video.mp4             RGB | coloured depth with its colour bar, at the stored frame rate
    OUT/predict.json          what was run on what, and the conventions above

NNNN is the stored frame index (frame order in the clip), timestamps are NNNN / fps.
predict.json's "frames" says which pixels the maps cover: the stored frame, the crop
[x, y, w, h] of the source it was cut from, and whether it was undistorted (`prism-eval depth`
resizes a prediction onto ground truth only where that geometry allows it).
"""

from __future__ import annotations

import logging
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from prism.datasets.source import ClipSource, SourceFrame, SourceInfo, VideoClipSource, make_clip_id, read_rgb
from prism.pipeline import plotting
from prism.core.errors import InputError, PrismError
from prism.core.image_io import rgb_to_bgr, write_image
from prism.pipeline.store import COMPLETE, Store
from prism.core.video_writer import VideoWriter  # libx264 CRF 18, else MPEG-4 q 2; odd sides padded
from prism.train import map_record, trajectory_io
from prism.train.eval_report import write_json
from prism.train.evaluate import ClipSpec, Predictor, chain_poses, check_clip_inputs, predict_batches

__all__ = ["PREDICT_SCHEMA", "IMAGE_EXTENSIONS", "DEPTH_PNG_MAX", "PREDICT_DEPTH_FORMATS", "ImageFolderSource", "VideoWriter",
           "PredictOptions", "PredictSummary", "depth_to_png16", "stage_source", "checkpoint_spec",
           "choose_extractors", "open_clip", "predict_store_clip",
           "video_source", "image_source", "temporary_store"]

log = logging.getLogger(__name__)

PREDICT_SCHEMA = "prism-predict/1"
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
#: The 16-bit value of depth == max_depth.
DEPTH_PNG_MAX = 65535
#: What OUT/depth/ holds: 16-bit PNGs (quantised to max_depth / 65535) or float32 .npy arrays.
PREDICT_DEPTH_FORMATS = ("png16", "npy")
_NUMBER = re.compile(r"(\d+)")


def depth_to_png16(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """(H, W) depth in [0, max_depth] -> uint16, value = round(depth / max_depth * 65535)."""
    scaled = np.clip(np.asarray(depth, dtype=np.float64) / max_depth, 0.0, 1.0) * DEPTH_PNG_MAX
    return np.rint(scaled).astype(np.uint16)


# --- sources ---------------------------------------------------------------------------------------


def _natural_key(path: Path) -> tuple:
    return tuple(int(part) if part.isdigit() else part.lower() for part in _NUMBER.split(path.name))


@dataclass(frozen=True)
class ImageFolderSource(ClipSource):
    """A clip that is a folder of images, one frame per file, in numeric order of the names.

    Attributes:
        fps: the frame rate the images were taken at (for timestamps).
    """

    fps: float = 25.0

    def images(self) -> list[Path]:
        folder = Path(self.path)
        if not folder.is_dir():
            raise InputError(folder, "no such folder of images")
        files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
        if not files:
            raise InputError(folder, f"holds no image file ({', '.join(IMAGE_EXTENSIONS)})")
        return sorted(files, key=_natural_key)

    def files(self) -> list[Path]:
        return self.images()

    def validate(self) -> None:
        self.images()

    def info(self) -> SourceInfo:
        return SourceInfo(self.fps, len(self.images()), {"images": len(self.images())})

    def frames(self, threads: int = 0) -> Iterator[SourceFrame]:
        for index, path in enumerate(self.images()):
            yield SourceFrame(index, read_rgb(path))


def stage_source(
    source: ClipSource,
    work_store: Path,
    extractors: Sequence[Any],
    *,
    size: int,
    camera: Any = None,
    on_frames: Callable[[int], None] | None = None,
) -> tuple[Store, str]:
    """Ingest `source` into `work_store` as `prism-data ingest` would, then compute its maps.

    Args:
        source: a video or image-folder clip.
        work_store: a store folder to create (temporary).
        extractors: the map extractors to run (`choose_extractors`: the checkpoint's by default).
        size: side of the stored frames (the network's input size).
        camera: the source camera (undistortion), or None to crop and resize only.
    Returns:
        (the opened store, the clip id).
    """
    from prism.pipeline.ingest import IngestOptions, ingest_clip
    from prism.pipeline.maps.run import maps_for_clip

    options = IngestOptions(size=size, camera=camera.to_dict() if camera is not None else None)
    result = ingest_clip(work_store, source, options, progress=on_frames)
    if result.status != "ingested":
        raise PrismError(result.message or f"{source.path}: could not be read")
    if extractors:
        maps_for_clip(Store(work_store, mode="a"), source.clip_id, list(extractors), batch_size=8, overwrite=False)
    return Store(work_store), source.clip_id


def _weights_sha256(kind: str, weights: Path) -> str:
    """The sha256 `prism-data maps` records for a learned extractor's weights (file or folder)."""
    from prism.pipeline.maps.extractors import file_sha256
    from prism.pipeline.maps.learned import files_sha256, shades_files

    return files_sha256(shades_files(weights))[0] if kind == "lumnet" else file_sha256(weights)


def checkpoint_spec(checkpoint: str, name: str, trained: Mapping[str, Any]) -> str:
    """The `--edges` / `--lum` value that makes map `name` as the checkpoint's training maps were made.

    Raises:
        InputError: a learned extractor whose recorded weights are gone or changed (sha256), or
            one that cannot be run here: naming the weights and the option to pass.
    """
    option = map_record.MAP_OPTIONS[name]
    kind = map_record.extractor_kind(trained)
    if kind == "classical":
        return "classical"
    expected = str(trained.get("weights_sha256") or "")
    weights = trained.get("weights")
    if kind is None or not weights:
        raise InputError(checkpoint, f"was trained on {name!r} maps made by {map_record.describe(trained)}, which "
                                     f"prism-eval predict cannot make; pass {option} SPEC and {map_record.ALLOW_FLAG}")
    weights = Path(weights)
    if not weights.exists():
        raise InputError(weights, f"not found: {checkpoint} was trained on {name!r} maps made with these weights "
                                  f"(sha256 {expected[:12]}); pass {option} {kind}:PATH to a copy of them (or another "
                                  f"extractor and {map_record.ALLOW_FLAG})")
    found = _weights_sha256(kind, weights)
    if found != expected:
        raise InputError(weights, f"has sha256 {found[:12]}, but {checkpoint} was trained on {name!r} maps made with "
                                  f"weights of sha256 {expected[:12]}; pass {option} {kind}:PATH to those weights (or "
                                  f"other ones and {map_record.ALLOW_FLAG})")
    return f"{kind}:{weights}"


def choose_extractors(
    predictor: Any,
    given: Mapping[str, str | None],
    allow_other: bool,
    source: str,
    device: str = "cpu",
) -> tuple[list[Any], map_record.MapsCheck]:
    """The extractors that make a new source's maps, and their check against the training maps.

    By default (`given[name]` None) each map is made as the checkpoint's training maps were
    (its record: the classical extractor, or DexiNed / LumNet from the recorded weights, checked
    by sha256); a checkpoint without a record falls back to classical maps, which the check then
    refuses without `allow_other`. A given spec (`classical`, `dexined:W`, `lumnet:W`) of
    another kind is refused unless `allow_other`.

    Args:
        predictor: a CheckpointPredictor (`required_maps`, `maps_record`, `source`).
        given: {"edge": the --edges value or None, "lum": the --lum value or None}.
        allow_other: the user's --allow-other-maps.
        source: the video or image folder (named in messages).
        device: where learned extractors run.
    Raises:
        InputError: see `checkpoint_spec` and `prism.train.map_record.check_maps`.
    """
    from prism.pipeline.maps.run import MapsRequest, build_extractors

    names = [n for n in predictor.required_maps() if n in map_record.MAP_OPTIONS]
    record = predictor.maps_record
    trained = {name: (record or {}).get(name) for name in names}
    specs = {}
    for name in names:
        runnable = map_record.extractor_kind(trained[name]) is not None
        specs[name] = given.get(name) or (checkpoint_spec(predictor.source, name, trained[name]) if runnable
                                          else "classical")
    output = ((trained.get("edge") or {}).get("parameters") or {}).get("output") or "mean"
    request = MapsRequest(edges=specs.get("edge"), lum=specs.get("lum"), device=device,
                          edge_output=output if output in ("mean", "fused") else "mean")
    extractors = build_extractors(request)
    labels = {name: f"{source} with {map_record.MAP_OPTIONS[name]} {spec}" for name, spec in specs.items()}
    used = {e.map_name: {labels[e.map_name]: map_record.provenance(e.info)} for e in extractors}

    def fix(name: str, prov: Mapping[str, Any]) -> str:
        default = map_record.extractor_spec(prov)
        if given.get(name) and map_record.extractor_kind(prov) is not None:
            return f"leave {map_record.MAP_OPTIONS[name]} out to make them as its training maps were ({default})"
        return "this version of prism makes no maps of that kind"

    check = map_record.check_maps(predictor.source, record, names, used, allow_other, where=lambda label: label,
                                  fix=fix)
    return extractors, check


def video_source(path: Path, camera: Any = None) -> VideoClipSource:
    """A raw video as a clip source (validated: it opens and states a frame rate)."""
    path = Path(path)
    source = VideoClipSource(make_clip_id("videos", path.stem), "videos", path, camera, {"name": path.stem})
    source.validate()
    return source


def image_source(folder: Path, fps: float) -> ImageFolderSource:
    """A folder of images as a clip source (validated: it holds images)."""
    folder = Path(folder)
    if not fps > 0:
        raise InputError("--fps", f"expected a frame rate > 0, got {fps}")
    source = ImageFolderSource(make_clip_id("images", folder.resolve().name), "images", folder, None,
                               {"name": folder.name}, fps=float(fps))
    source.validate()
    return source


# --- prediction ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PredictOptions:
    """Options of `predict_store_clip`.

    Attributes:
        batch_size: frames per network call.
        video: write OUT/video.mp4.
        max_depth: the depth PNGs' full scale (the checkpoint's model.max_depth).
        depth_format: "png16" (OUT/depth/NNNN.png) or "npy" (float32 OUT/depth/NNNN.npy).
    """

    batch_size: int = 16
    video: bool = True
    max_depth: float = 100.0
    depth_format: str = "png16"

    def __post_init__(self):
        if self.depth_format not in PREDICT_DEPTH_FORMATS:
            raise InputError("--depth-format", f"expected one of {', '.join(PREDICT_DEPTH_FORMATS)}, "
                                               f"got {self.depth_format!r}")


@dataclass
class PredictSummary:
    """What `predict_store_clip` wrote."""

    out: Path
    clip_id: str
    n_frames: int
    fps: float
    files: dict[str, str] = field(default_factory=dict)
    codec: str | None = None


def open_clip(store: Store, clip_id: str) -> Any:
    """The complete clip `clip_id` of `store`; InputError naming the store and its clips otherwise."""
    if store.status(clip_id) != COMPLETE:
        known = store.clip_ids()
        shown = ", ".join(known[:8]) + (f" and {len(known) - 8} more" if len(known) > 8 else "")
        raise InputError(store.path, f"has no complete clip {clip_id!r} (clips: {shown or 'none'})")
    return store.clip(clip_id)


def predict_store_clip(
    store: Store,
    clip_id: str,
    predictor: Predictor,
    out: Path,
    options: PredictOptions = PredictOptions(),
    *,
    source: dict | None = None,
    fps: float | None = None,
    maps: Mapping[str, Any] | None = None,
    on_frames: Callable[[int], None] | None = None,
) -> PredictSummary:
    """Predict every frame of a stored clip and write the output folder (module doc).

    Args:
        store, clip_id: the clip.
        predictor: the model.
        out: the output folder (created).
        options: batch size, video, PNG scale.
        source: what the clip came from, recorded in predict.json.
        fps: frame rate for timestamps and the video (default: the clip's, else 25).
        maps: the maps' check against the training maps (`MapsCheck.doc`), recorded in predict.json.
    """
    clip = open_clip(store, clip_id)
    spec = ClipSpec(clip_id, tuple(range(clip.n_frames)))
    if not spec.frames:
        raise InputError(f"{store.path}/clips/{clip_id}", "has no frames")
    check_clip_inputs(store, [spec], predictor)
    fps = float(fps or clip.attrs.get("fps") or 25.0)
    out = Path(out)
    depth_dir, colour_dir = out / "depth", out / "depth_color"
    for folder in (depth_dir, colour_dir):
        folder.mkdir(parents=True, exist_ok=True)
    valid = clip.read("valid") if clip.has("valid") else None
    if valid is not None:
        write_image(out / "valid.png", (valid > 0).astype(np.uint8) * 255)
    video = VideoWriter(out / "video.mp4", fps) if options.video else None
    npy = options.depth_format == "npy"
    relative = []
    limits = None  # one colour scale for the clip's pictures and video, from its first batch
    try:
        for step in predict_batches(clip, spec, predictor, options.batch_size):
            batch = step.batch
            limits = limits or plotting.depth_limits(step.depth, valid=batch.valid)
            for i, frame in enumerate(batch.frames):
                name = f"{int(frame):04d}.png"
                if npy:
                    np.save(depth_dir / f"{int(frame):04d}.npy", np.asarray(step.depth[i], dtype=np.float32))
                else:
                    write_image(depth_dir / name, depth_to_png16(step.depth[i], options.max_depth))
                coloured = plotting.depth_picture(step.depth[i], limits, batch.valid, unit="model units")
                write_image(colour_dir / name, rgb_to_bgr(coloured))
                if video is not None:
                    video.write(np.hstack([batch.rgb[i], coloured]))
            relative.append(step.relative)
            if on_frames is not None:
                on_frames(len(batch))
    finally:
        if video is not None:
            video.close()
    relative = np.concatenate(relative)
    frames = np.asarray(spec.frames, dtype=np.float64)
    poses = chain_poses(np.eye(4), relative)
    trajectory_io.write_tum(out / "trajectory.tum", poses, frames / fps)
    if len(relative):
        camera_in_previous = np.linalg.inv(relative)  # P_{k-1}^-1 P_k = inv(T_{k-1 -> k})
        trajectory_io.write_tum(out / "poses_relative.tum", camera_in_previous, frames[1:] / fps)
    files = {"depth": f"depth/NNNN.{'npy' if npy else 'png'}", "depth_color": "depth_color/NNNN.png", "trajectory": "trajectory.tum"}
    if len(relative):
        files["poses_relative"] = "poses_relative.tum"
    if valid is not None:
        files["valid"] = "valid.png"
    if video is not None:
        files["video"] = "video.mp4"
    summary = PredictSummary(out, clip_id, len(spec.frames), fps, files, video.codec if video is not None else None)
    write_json(out / "predict.json", {
        "schema": PREDICT_SCHEMA,
        "source": dict(source or {"store": str(store.path), "clip": clip_id}),
        "clip": clip_id,
        "n_frames": len(spec.frames),
        "fps": fps,
        "K": clip.K,
        "predictor": predictor.describe(),
        "maps": None if maps is None else dict(maps),
        "depth_format": options.depth_format,
        **({"depth_npy": {"encoding": "float32 (H, W), depth = value", "units_per_value": 1.0, "unit": _UNIT}}
           if npy else {"depth_png": {
               "encoding": "uint16, value = round(depth / max_depth * 65535)",
               "max_depth": options.max_depth,
               "units_per_value": options.max_depth / DEPTH_PNG_MAX,
               "unit": _UNIT,
           }}),
        "frames": _frame_geometry(clip),
        "poses": {
            "trajectory": "camera-to-world, chained from identity: P_0 = I, P_k = P_{k-1} inv(T_{k-1 -> k})",
            "poses_relative": "line k >= 1: camera k in camera k-1's frame, P_{k-1}^-1 P_k",
            "timestamps": "stored frame index / fps",
        },
        "video_codec": summary.codec,
        "files": files,
    })
    return summary


_UNIT = "the network's depth unit (self-supervised: arbitrary scale; median-scale to compare)"


def _frame_geometry(clip: Any) -> dict:
    """Which source pixels the stored frames show: size [H, W], the crop [x, y, w, h] of the
    source frame ([H, W] source_size) they were cut from, and whether they were undistorted
    (a camera was given at ingest). None where the clip does not record it."""
    attrs = clip.attrs
    return {
        "size": [int(n) for n in clip.array("rgb").shape[1:3]],
        "source_size": attrs.get("source_size"),
        "crop": attrs.get("crop"),
        "undistorted": bool(attrs.get("camera")),
    }


def temporary_store(out: Path, keep: bool) -> tuple[Path, Callable[[], None]]:
    """A store folder for staged sources: OUT/store.zarr when kept, else a temporary folder."""
    out.mkdir(parents=True, exist_ok=True)
    if keep:
        path = out / "store.zarr"
        if path.exists():
            shutil.rmtree(path)
        return path, lambda: None
    folder = Path(tempfile.mkdtemp(prefix=".prism-predict-", dir=out))
    return folder / "store.zarr", lambda: shutil.rmtree(folder, ignore_errors=True)
