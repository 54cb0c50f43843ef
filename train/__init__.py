"""prism.train: the trainer (config, data, tasks, losses, loop, checkpoints), evaluation and comparison.

Layer 6 of 7: imports prism.samplers, .manifests, .pipeline, .datasets, .models and .core; only
prism.cli imports it. The order is written in prism.core's docstring and kept by
pyproject.toml's import contracts.
"""
