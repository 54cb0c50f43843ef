"""Map extractors: what `prism-data maps` runs on each batch of frames.

An extractor turns a batch of stored frames into one map per frame in [0, 1] and says, in
`info`, exactly what made the map (extractor name and version, weights file and its hash, the
output convention), which `maps` records in the store beside the array.
"""

from __future__ import annotations

import hashlib
import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from prism.core.errors import InputError
from prism.pipeline.maps import classical

MAP_NAMES = ("edge", "lum")


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass
class Extractor:
    """One map's extractor.

    Attributes:
        map_name: "edge" or "lum": the store array it writes.
        info: provenance written into the store (`extractor`, `weights`, `weights_sha256`, ...).
        fn: (frames (B, H, W, 3) uint8 RGB, valid (H, W) uint8) -> (B, H, W) float32 in [0, 1].
    """

    map_name: str
    info: dict[str, Any]
    fn: Callable[[np.ndarray, np.ndarray], np.ndarray] = field(repr=False)

    def __call__(self, frames: np.ndarray, valid: np.ndarray) -> np.ndarray:
        maps = np.clip(self.fn(frames, valid), 0.0, 1.0, dtype=np.float32)
        # Maps are masked by the clip's valid mask: nothing outside the scene carries signal.
        maps *= (valid > 0)[None]
        return maps


def _defaults(fn: Callable, *names: str) -> dict[str, Any]:
    """The keyword defaults `fn` runs with (JSON types: tuples as lists), recorded as the map's
    parameters, so a change of a default shows in the store, not only in the code."""
    params = inspect.signature(fn).parameters
    return {name: list(params[name].default) if isinstance(params[name].default, tuple) else params[name].default
            for name in names}


def _per_frame(fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    return lambda frames, valid: np.stack([fn(f, valid) for f in frames])


def classical_edge_extractor() -> Extractor:
    return Extractor("edge", {"extractor": classical.EDGE_EXTRACTOR, "learned": False,
                              "parameters": _defaults(classical.classical_edges, "scales", "thin"),
                              "convention": "[0,1], thin multi-scale edges of the log diffuse (specular-free) value"},
                     _per_frame(classical.classical_edges))


def classical_lum_extractor() -> Extractor:
    return Extractor("lum", {"extractor": classical.LUM_EXTRACTOR, "learned": False,
                             "parameters": _defaults(classical.classical_luminance, "sigma"),
                             "convention": "[0,1], smoothed diffuse (specular-free) linear value channel"},
                     _per_frame(classical.classical_luminance))


def parse_spec(spec: str, option: str) -> tuple[str, Path | None]:
    """Split `name[:WEIGHTS]` (e.g. `dexined:ckpt.pth`, `classical`) into name and weights path.

    WEIGHTS is a file or, for extractors whose weights are several files (LumNet), a folder.
    """
    name, _, weights = spec.partition(":")
    name = name.strip().lower()
    if not name:
        raise InputError(option, f"empty extractor in {spec!r}; expected NAME or NAME:WEIGHTS")
    path = Path(weights) if weights else None
    if path is not None and not path.exists():
        raise InputError(path, f"weights file for {option} not found")
    return name, path
