"""Manifests: the versioned JSON files that say which store frames a run uses.

`schema` holds the typed model (`Manifest`, `load_manifest`, `save_manifest`, `ManifestError`),
`splits` the canonical split definitions shipped in `data/` (the C3VD split, the paper's
Hyper-Kvasir videos), `inspect` the `prism-data inspect MANIFEST` report, `official` the rule
that keeps official test clips out of training unless a manifest records that it may hold them.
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
from prism.manifests.splits import c3vd_split, paper_video_ids, paper_video_order

__all__ = [
    "MANIFEST_SCHEMA",
    "ClipEntry",
    "Manifest",
    "ManifestError",
    "c3vd_split",
    "is_manifest_file",
    "load_manifest",
    "paper_video_ids",
    "paper_video_order",
    "save_manifest",
]
