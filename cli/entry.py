"""The console scripts' entry points, kept free of imports.

Ingest, maps and the training loader start their worker processes with spawn, and a spawned
process first re-imports its parent's main module. For a console script that is the script
itself, which imports the module its entry point names: naming a CLI module there made every
worker import typer and every command's dependencies (about 0.3-0.5 s a worker) before its
first job. Each function here imports its CLI only when called, which a worker never does.
"""

from __future__ import annotations


def prism_data() -> None:
    """`prism-data`."""
    from prism.cli.data import main

    main()


def prism_demo() -> None:
    """`prism-demo`."""
    from prism.cli.demo import main

    main()


def prism_eval() -> None:
    """`prism-eval`."""
    from prism.cli.eval import main

    main()


def prism_train() -> None:
    """`prism-train`."""
    from prism.cli.train import main

    main()
