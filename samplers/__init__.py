"""Samplers: from store clips to the samples of a manifest.

`clips` (what sampling reads from the store), `splits` (the video, prism and dataset split
schemes), `intervals` (one, per-dataset or motion-chosen intervals), `triplets` (the samples
of one clip), `motion` (inter-frame motion statistics, plotted by prism.pipeline.plotting),
`build` (the whole `prism-data sample` as one call).
"""
