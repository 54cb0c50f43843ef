"""prism.datasets.registry: the adapters as a table, and the two questions asked by name."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest

from prism.core.errors import InputError
from prism.datasets.registry import ADAPTERS, DATASETS, enumerate_dataset


def test_every_row_names_an_adapter_that_takes_its_options():
    assert DATASETS == ("hyperkvasir", "c3vd", "segcol", "endomapper", "videos")
    for name, adapter in ADAPTERS.items():
        module = importlib.import_module(f"prism.datasets.{adapter.module}")
        parameters = inspect.signature(module.enumerate_clips).parameters
        assert {"root", "camera", *adapter.options} <= set(parameters), name
        assert hasattr(module, "canonical_split") == adapter.has_split, name


def test_an_unknown_dataset_and_an_option_of_another_dataset_are_refused_by_name(tmp_path: Path):
    with pytest.raises(InputError, match="unknown dataset 'kvasir'; expected one of hyperkvasir, c3vd"):
        enumerate_dataset("kvasir", tmp_path)
    with pytest.raises(InputError, match="--videos: applies to hyperkvasir only, not segcol"):
        enumerate_dataset("segcol", tmp_path, videos="paper")


def test_a_dataset_is_enumerated_by_its_adapter(tmp_path: Path):
    with pytest.raises(InputError, match="no C3VD sequence found"):
        enumerate_dataset("c3vd", tmp_path)
