"""`prism-data`: one module per command group, each registering on the shared typer app."""

from prism.cli.app import app

# Importing a command module registers its commands on `app`.
from prism.cli.data import export, ingest, inspect, maps, synth  # noqa: F401,E402
from prism.cli.data import sample, stats  # noqa: F401,E402


def main() -> None:
    """Entry point of the `prism-data` console script."""
    app(prog_name="prism-data")
