"""prism.cli: the command lines and the console scripts' entry points, the top layer.

`entry` (the console scripts, import-free: spawned workers re-import it), `app` and `options`
(the typer app and option checks every command line shares), `data` (prism-data, one module per
command), `train` and `sweep` (prism-train), `eval` (prism-eval), `demo` (prism-demo). Commands
are thin: parse options, call a library function below, map errors to one line and an exit code.

Layer 7 of 7, the top: imports any layer below; nothing imports it. The order is written in
prism.core's docstring and kept by pyproject.toml's import contracts.
"""
