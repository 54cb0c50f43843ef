"""The layers of the package (pyproject.toml's [tool.importlinter]): every import goes down.

Runs import-linter on the installed `prism.*` packages, so the README's test command and
.ci/run both fail on an upward import (function-level ones included: grimp reads every import
statement of a module). The second half checks that the contracts can fail at all: the same
configuration, on the real graph plus one probe import, must report that import.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = REPO / "pyproject.toml"

# Runs import-linter in a fresh interpreter (its console would otherwise share pytest's), on the
# graph it builds from the installed packages, with `extra` imports added to that graph first.
_LINT = """
import sys
from importlinter.application.app_config import settings
from importlinter.cli import lint_imports

extra = {extra!r}
builder = settings.GRAPH_BUILDER


class WithProbe:
    def build(self, **options):
        graph = builder.build(**options)
        for importer, imported in extra:
            if imported not in graph.modules:
                graph.add_module(imported, is_squashed=True)
            graph.add_import(importer=importer, imported=imported, line_number=1, line_contents="probe")
        return graph


settings.configure(GRAPH_BUILDER=WithProbe())
sys.exit(lint_imports(config_filename={config!r}, no_cache=True, no_logo=True))
"""


def lint(extra: tuple[tuple[str, str], ...] = ()) -> subprocess.CompletedProcess:
    code = _LINT.format(extra=list(extra), config=str(PYPROJECT))
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)


def _config() -> dict:
    with PYPROJECT.open("rb") as handle:
        return tomllib.load(handle)


def test_every_import_goes_down_the_layers_and_keeps_the_forbidden_contracts():
    result = lint()
    assert result.returncode == 0, result.stdout + result.stderr
    contracts = _config()["tool"]["importlinter"]["contracts"]
    assert f"Contracts: {len(contracts)} kept, 0 broken." in result.stdout


def test_every_installed_package_is_a_layer():
    """A new top-level package must be given a place in the order, or nothing checks it."""
    config = _config()
    installed = {p for p in config["tool"]["setuptools"]["packages"] if p.count(".") == 1}
    lint_config = config["tool"]["importlinter"]
    layers = next(c for c in lint_config["contracts"] if c["type"] == "layers")["layers"]
    in_layers = {name.strip() for layer in layers for name in layer.split("|")}
    assert installed == set(lint_config["root_packages"]) == in_layers


@pytest.mark.parametrize("importer, imported, message", [
    ("prism.core.errors", "prism.cli.app", "prism.core is not allowed to import prism.cli"),
    ("prism.pipeline.maps.learned", "prism.train.checkpoint", "prism.pipeline is not allowed to import prism.train"),
    ("prism.datasets.c3vd", "prism.models.weights", "prism.datasets is not allowed to import prism.models"),
    ("prism.train.loop", "typer", "prism.train is not allowed to import typer"),
    ("prism.samplers.motion", "torch", "prism.samplers is not allowed to import torch"),
], ids=["upward", "maps-to-train", "between-siblings", "typer-outside-cli", "torch-in-samplers"])
def test_a_forbidden_import_breaks_a_contract_and_is_named(importer, imported, message):
    result = lint(((importer, imported),))
    assert result.returncode == 1, result.stdout + result.stderr
    assert message in result.stdout
    assert f"{importer} -> {imported} (l.1)" in result.stdout
