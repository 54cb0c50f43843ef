"""Samplers: from store clips to the samples of a manifest.

`clips` (what sampling reads from the store), `splits` (the video, prism and dataset split
schemes), `intervals` (one, per-dataset or motion-chosen intervals), `triplets` (the samples
of one clip), `motion` (inter-frame motion statistics, plotted by prism.pipeline.plotting),
`build` (the whole `prism-data sample` as one call).

Layer 5 of 7: imports prism.manifests, .pipeline, .datasets, .models and .core only. The order
is written in prism.core's docstring and kept by pyproject.toml's import contracts.
"""
