"""prism.core: the ground floor, what every stage needs and that needs nothing of prism.

`errors` (the typed errors and `plural`), `version`, `paths` (where data lives), `cameras`
(camera models, calibration loaders, undistortion), `decode` (video decoding), `frames` (crop,
undistort, resize of one frame), `video_writer`, `worker_pool` and `interrupt` (worker
processes and Ctrl-C), `devices` (which torch device a command runs on; torch imported lazily).
Dataset facts do not belong here: a camera of one dataset lives with its adapter.

Layer 1 of 7. The layers, top to bottom: each imports only from the layers below it, function-level
imports included (pyproject.toml's import-linter contracts, checked by tests/test_architecture.py
and .ci/run; typer only in prism.cli, torch not in core, datasets, manifests or samplers):

    prism.cli        command lines and entry points (prism-data, -train, -eval, -demo)
    prism.train      trainer, evaluation, comparison
    prism.samplers   from store clips to the samples of a manifest
    prism.manifests  the manifest files and the split rules
    prism.pipeline   the store, ingest, maps, export
    prism.datasets | prism.models   dataset adapters and facts | the networks (independent)
    prism.core       errors, version, paths, cameras, decode, frames, video writer, workers
"""
