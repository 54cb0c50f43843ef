"""prism.datasets: the dataset adapters (one module each) and the facts of each dataset.

`registry` (the adapters by name, a table), `source` (what an adapter yields), one module per
dataset (`hyperkvasir`, `c3vd`, `segcol`, `endomapper`, `videos`) holding its layout, its
cameras and its published splits (`data/`), and `synthetic` (the procedural colon and the
writers of each dataset's layout).

Layer 2 of 7, beside prism.models (neither imports the other): imports prism.core only. The
order is written in prism.core's docstring and kept by pyproject.toml's import contracts.
"""
