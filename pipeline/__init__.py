"""prism.pipeline: the store, ingest, maps and export.

`store` (the Zarr store and its files), `ingest` (raw datasets to the store), `maps` (edge and
luminance maps), `export`, `inspect`, `recipe`, `overlap`, `valid_mask`, `provenance`, `atomic`.

Layer 3 of 7: imports prism.datasets, prism.models and prism.core only. The order is written in
prism.core's docstring and kept by pyproject.toml's import contracts.
"""
