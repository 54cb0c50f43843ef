"""Manifests: the versioned JSON files that say which store frames a run uses.

`schema` holds the typed model (`Manifest`, `load_manifest`, `save_manifest`, `ManifestError`),
`splits` the split names and the split a dataset itself gives a clip (the datasets ship their
own split files: `prism.datasets.c3vd.paper_split`, `prism.datasets.hyperkvasir.paper_video_ids`),
`inspect` the `prism-data inspect MANIFEST` report, `official` the rule that keeps official test clips out of training unless a manifest records that it may hold them.

Layer 4 of 7: imports prism.pipeline, .datasets, .models and .core only. The order is written in
prism.core's docstring and kept by pyproject.toml's import contracts.
"""

from prism.manifests.schema import (
    MANIFEST_SCHEMA,
    ClipEntry,
    Manifest,
    ManifestError,
    is_manifest_file,
    load_manifest,
    save_manifest,
)

__all__ = [
    "MANIFEST_SCHEMA",
    "ClipEntry",
    "Manifest",
    "ManifestError",
    "is_manifest_file",
    "load_manifest",
    "save_manifest",
]
