"""The distribution installs every folder under the prism namespace, shadowing nothing."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

from tests.conftest import REPO


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_prism_datasets_imports_beside_another_top_level_datasets_module(tmp_path: Path):
    # A user with Hugging Face's `datasets` installed must still get ours as prism.datasets.
    impostor = tmp_path / "datasets"
    impostor.mkdir()
    (impostor / "__init__.py").write_text("IMPOSTOR = True\n")
    code = (
        "import datasets, prism.datasets, prism.datasets.synthetic;"
        "assert datasets.IMPOSTOR;"
        "assert not hasattr(prism.datasets, 'IMPOSTOR');"
        "print(prism.datasets.__name__)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
        env={"PYTHONPATH": str(tmp_path), "PATH": ""},
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "prism.datasets"


def test_every_subpackage_folder_is_listed_for_regular_installs():
    config = _pyproject()["tool"]["setuptools"]
    listed = set(config["packages"])
    found = set()
    for name, folder in config["package-dir"].items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            found.add(".".join([name, *rel.parts]))
    assert found == listed, f"unlisted: {sorted(found - listed)}; stale: {sorted(listed - found)}"


def test_wheel_holds_the_packages_under_prism(tmp_path: Path):
    # What `pip install .` installs: build the wheel without network and look inside.
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(REPO)],
        check=True, capture_output=True,
    )
    (wheel,) = tmp_path.glob("prism_endo-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for module in ("prism/pipeline/store.py", "prism/datasets/__init__.py", "prism/train/__init__.py",
                   "prism/samplers/__init__.py", "prism/manifests/__init__.py", "prism/core/errors.py",
                   "prism/models/__init__.py", "prism/cli/entry.py", "prism/cli/eval/run.py"):
        assert module in names
    # The splits the datasets ship (prism.datasets.source.shipped_lines reads them).
    for data in ("c3vd_split.txt", "hyperkvasir_paper_videos.txt", "hyperkvasir_paper_order.txt"):
        assert f"prism/datasets/data/{data}" in names
    assert not any(n.startswith(("datasets/", "pipeline/", "tests/")) for n in names)
