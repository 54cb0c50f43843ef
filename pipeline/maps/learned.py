"""Learned map extractors: EdgeNet (DexiNed) edges and LumNet (SHADeS) shading, from local weights.

Weights are read with ``torch.load(weights_only=True)`` only: a weights file is data, and a
pickle that asks to build any Python object other than tensors and plain containers is refused
before anything in it runs.

Accepted weights:

* ``--edges dexined:FILE``: an official DexiNed state dict (``10_model.pth``, keys ``block_1...``,
  optionally with DataParallel's ``module.`` prefix), an EdgeNet state dict (keys
  ``dexined.block_1...``), or a prism training checkpoint (``"format": "prism-checkpoint/1"``
  with ``models["edgenet"]``, what ``prism-train --preset edgenet`` writes).
* ``--lum lumnet:FOLDER``: the folder of SHADeS's ``decompose_encoder.pth`` and
  ``decompose.pth`` (or the path of either file; its folder is used).

Inference runs in batches under ``torch.inference_mode`` on the requested device, with bf16
autocast on CUDA (``precision="auto"``) and fp32 on the CPU. Each extractor's ``info`` names
the architecture, the weights and their sha256 and the output convention, which is what
`prism-data maps` compares to decide whether stored maps are already the requested ones.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
import torch.nn.functional as F

from prism.core.errors import InputError
from prism.pipeline.maps.extractors import Extractor, file_sha256
from prism.core.devices import resolve_device
from prism.models.dexined import EdgeNet
from prism.models.lumnet import SIDE_MULTIPLE as LUMNET_SIDE_MULTIPLE
from prism.models.lumnet import LumNet, load_shades
from prism.models.weights import CHECKPOINT_FORMAT, load_into, read_weights_file, strip_prefix

log = logging.getLogger(__name__)

DEXINED_EXTRACTOR = "dexined/official-architecture"
LUMNET_EXTRACTOR = "lumnet/shades-decomposition"
EDGE_CONVENTIONS = {
    "mean": "mean of the 7 sigmoid outputs (6 sides + fused), each min-max normalised per frame",
    "fused": "sigmoid of the fused output",
}
LUM_CONVENTION = "shading sigmoid of the SHADeS albedo/shading decomposition, RGB in [0, 1]"
SHADES_FILES = ("decompose_encoder.pth", "decompose.pth")
PRECISIONS = ("auto", "bf16", "fp32")
LUMNET_MIN_SIDE = 2 * LUMNET_SIDE_MULTIPLE


# --- reading weights ---------------------------------------------------------------------------


read_weights = read_weights_file  # kept name: the maps stage's callers and tests use it


def _state_dict(payload: Any, path: Path, what: str) -> dict[str, torch.Tensor]:
    if not isinstance(payload, Mapping) or not payload:
        found = type(payload).__name__ if not isinstance(payload, Mapping) else "an empty mapping"
        raise InputError(path, f"expected {what} (a mapping of names to tensors), got {found}")
    return dict(payload)


def _check_mostly_matches(state: Mapping[str, Any], module: torch.nn.Module, path: Path, what: str) -> None:
    """A file of another network entirely gets a short message, not a list of every missing key
    (the strict loader still names the few keys of a near-miss)."""
    expected = set(module.state_dict())
    shared = len(expected & set(state))
    if shared < len(expected) // 2:
        first = ", ".join(list(state)[:3])
        raise InputError(
            path, f"holds {shared} of the {len(expected)} keys of {what} (its first keys: {first}); is it a {what} file?"
        )


def load_edgenet(path: Path) -> tuple[EdgeNet, str]:
    """An EdgeNet (eval mode, CPU) filled from `path`; returns it and the file's format.

    The format is one of "official DexiNed state dict", "EdgeNet state dict",
    "prism checkpoint". Every key must match (strict): a file of another network is an
    InputError naming the missing and unexpected keys.
    """
    path = Path(path)
    payload = read_weights(path)
    model = EdgeNet()
    if isinstance(payload, Mapping) and "format" in payload:
        if payload.get("format") != CHECKPOINT_FORMAT:
            raise InputError(path, f"checkpoint format {payload.get('format')!r}; expected {CHECKPOINT_FORMAT!r}")
        models = payload.get("models")
        if not isinstance(models, Mapping) or "edgenet" not in models:
            held = sorted(models) if isinstance(models, Mapping) else []
            raise InputError(
                path, f"prism checkpoint without an 'edgenet' model (it holds {held}); train one with --preset edgenet"
            )
        state = _state_dict(models["edgenet"], path, "an EdgeNet state dict")
        _check_mostly_matches(state, model, path, "EdgeNet")
        load_into(model, state, source=path)
        fmt = "prism checkpoint"
    else:
        state, renamed = strip_prefix(_state_dict(payload, path, "a DexiNed state dict"), "module.")
        if all(key.startswith("dexined.") for key in state):
            _check_mostly_matches(state, model, path, "EdgeNet")
            load_into(model, state, source=path, renamed=renamed)
            fmt = "EdgeNet state dict"
        else:
            _check_mostly_matches(state, model.dexined, path, "DexiNed")
            load_into(model.dexined, state, source=path, renamed=renamed)
            fmt = "official DexiNed state dict"
    return model.eval(), fmt


def shades_files(path: Path) -> dict[str, Path]:
    """The two SHADeS files from their folder or the path of either one."""
    path = Path(path)
    if path.is_file():
        if path.name not in SHADES_FILES:
            raise InputError(path, f"expected the folder of {' and '.join(SHADES_FILES)} (or one of them)")
        path = path.parent
    if not path.is_dir():
        raise InputError(path, "LumNet weights folder not found")
    files = {name: path / name for name in SHADES_FILES}
    absent = [name for name, file in files.items() if not file.is_file()]
    if absent:
        raise InputError(path, f"LumNet weights folder lacks {' and '.join(absent)}")
    return files


def load_lumnet(path: Path) -> tuple[LumNet, dict[str, Path]]:
    """A LumNet (eval mode, CPU) filled from SHADeS's two files; returns it and the files used.

    A decoder file with a ``decoder.14`` head (the SHADeS++ specular mask) builds the model with
    that head, so both releases load strictly.
    """
    files = shades_files(path)
    # Check both files are plain data before the model's loader reads them.
    read_weights(files["decompose_encoder.pth"])
    decoder = _state_dict(read_weights(files["decompose.pth"]), files["decompose.pth"], "a SHADeS decoder state dict")
    model = LumNet(specular_mask_head=any(key.startswith("decoder.14.") for key in decoder))
    _check_mostly_matches(decoder, model.decoder, files["decompose.pth"], "the SHADeS decoder")
    load_shades(model, encoder_path=files["decompose_encoder.pth"], decoder_path=files["decompose.pth"])
    return model.eval(), files


def files_sha256(files: Mapping[str, Path]) -> tuple[str, dict[str, str]]:
    """One sha256 over several named files (name and content hash of each), and each file's hash."""
    each = {name: file_sha256(file) for name, file in sorted(files.items())}
    digest = hashlib.sha256("".join(f"{name}\t{h}\n" for name, h in each.items()).encode())
    return digest.hexdigest(), each


# --- inference ---------------------------------------------------------------------------------


def resolve_precision(device: torch.device, precision: str) -> str:
    """"bf16" or "fp32": `auto` is bf16 on CUDA (tensor cores) and fp32 on the CPU."""
    if precision not in PRECISIONS:
        raise InputError("precision", f"{precision!r}; expected one of {', '.join(PRECISIONS)}")
    if precision == "auto":
        return "bf16" if device.type == "cuda" else "fp32"
    return precision


@contextlib.contextmanager
def inference_context(device: torch.device, precision: str) -> Iterator[None]:
    """inference_mode, plus bf16 autocast on `device` when `precision` is bf16."""
    with torch.inference_mode():
        if precision == "bf16":
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16):
                yield
        else:
            yield


def _to_device(frames: np.ndarray, device: torch.device) -> torch.Tensor:
    """(B, H, W, 3) uint8 numpy -> (B, 3, H, W) uint8 on `device` (copied as uint8: 4x less than float)."""
    tensor = EdgeNet.from_frames(frames)
    if device.type == "cuda":
        tensor = tensor.pin_memory().to(device, non_blocking=True)
    return tensor


def edgenet_maps(model: EdgeNet, frames: np.ndarray, output: str, device: torch.device, precision: str) -> np.ndarray:
    """(B, H, W, 3) uint8 RGB frames -> (B, H, W) float32 edge maps in [0, 1]."""
    with inference_context(device, precision):
        maps = model.edge_map(_to_device(frames, device), output=output)
    return maps[:, 0].float().cpu().numpy()


def _padded_side(side: int) -> int:
    return -(-side // LUMNET_SIDE_MULTIPLE) * LUMNET_SIDE_MULTIPLE


def lumnet_maps(model: LumNet, frames: np.ndarray, device: torch.device, precision: str) -> np.ndarray:
    """(B, H, W, 3) uint8 RGB frames -> (B, H, W) float32 shading in [0, 1].

    LumNet needs sides that are multiples of 32, and at least 64 (its decoder reflection-pads the
    1/32-scale features, which needs 2 pixels): the frames are edge-padded and the map cropped.
    """
    h, w = frames.shape[1:3]
    with inference_context(device, precision):
        images = _to_device(frames, device).float() / 255.0
        pad_h, pad_w = (max(_padded_side(h), LUMNET_MIN_SIDE) - h, max(_padded_side(w), LUMNET_MIN_SIDE) - w)
        if pad_h or pad_w:
            images = F.pad(images, (0, pad_w, 0, pad_h), mode="replicate")
        shading = model.luminance(images)[:, 0, :h, :w]
    return shading.float().cpu().numpy()


# --- extractors --------------------------------------------------------------------------------


def dexined_extractor(
    weights: Path, device: str, output: str, weights_sha256: str, precision: str = "auto"
) -> Extractor:
    """The EdgeNet edge extractor for `prism-data maps --edges dexined:WEIGHTS`.

    Args:
        weights: an official DexiNed state dict, an EdgeNet state dict or a prism checkpoint.
        device: cpu, cuda or cuda:N.
        output: "mean" or "fused" (see :meth:`EdgeNet.edge_map`).
        weights_sha256: the file's sha256 (recorded; compared on reruns).
        precision: auto (bf16 autocast on CUDA, fp32 on the CPU), bf16 or fp32.
    """
    if output not in EDGE_CONVENTIONS:
        raise InputError("--edge-output", f"{output!r}; expected mean or fused")
    dev = resolve_device(device)
    prec = resolve_precision(dev, precision)
    model, fmt = load_edgenet(Path(weights))
    model.to(dev)
    log.info("EdgeNet from %s (%s) on %s, %s", weights, fmt, dev, prec)
    info = {
        "extractor": DEXINED_EXTRACTOR,
        "learned": True,
        "weights": str(Path(weights).resolve()),
        "weights_sha256": weights_sha256,
        "weights_format": fmt,
        "output": output,
        "parameters": {"output": output},  # what changes the maps; device and precision do not (much)
        "convention": EDGE_CONVENTIONS[output],
        "device": str(dev),
        "precision": prec,
    }
    return Extractor("edge", info, lambda frames, valid: edgenet_maps(model, frames, output, dev, prec))


def lumnet_extractor(weights: Path, device: str, precision: str = "auto") -> Extractor:
    """The LumNet shading extractor for `prism-data maps --lum lumnet:FOLDER`.

    Args:
        weights: the folder of decompose_encoder.pth and decompose.pth, or either file.
        device: cpu, cuda or cuda:N.
        precision: auto (bf16 autocast on CUDA, fp32 on the CPU), bf16 or fp32.
    """
    dev = resolve_device(device)
    prec = resolve_precision(dev, precision)
    model, files = load_lumnet(Path(weights))
    model.to(dev)
    digest, each = files_sha256(files)
    log.info("LumNet from %s on %s, %s", files["decompose.pth"].parent, dev, prec)
    info = {
        "extractor": LUMNET_EXTRACTOR,
        "learned": True,
        "weights": str(files["decompose.pth"].parent.resolve()),
        "weights_sha256": digest,
        "weights_files": each,
        "output": "shading",
        "parameters": {"output": "shading"},
        "convention": LUM_CONVENTION,
        "specular_mask_head": model.decoder.specular_mask_head,
        "device": str(dev),
        "precision": prec,
    }
    return Extractor("lum", info, lambda frames, valid: lumnet_maps(model, frames, dev, prec))
