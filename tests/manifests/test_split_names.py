"""prism.manifests.splits: the split vocabulary, and the split a dataset's own definition gives a clip."""

from __future__ import annotations

import pytest

from prism.core.errors import InputError
from prism.manifests.splits import canonical_split, normalise_split, official_split


def test_split_names_are_normalised():
    assert [normalise_split(n) for n in ("train", "valid", "Validation", "test", None)] == ["train", "val", "val", "test", None]
    with pytest.raises(InputError, match="holdout"):
        normalise_split("holdout")


def test_only_a_dataset_with_a_definition_gives_a_canonical_split():
    assert canonical_split("c3vd", "c3vd-desc_t4_a") == "test"
    assert canonical_split("C3VD", "/data/C3VD/sigmoid_t3_a_under_review") == "val"
    assert canonical_split("c3vd", "unknown") is None
    assert canonical_split("hyperkvasir", "cecum_t4_b") is None
    assert canonical_split("not-a-dataset", "cecum_t4_b") is None


def test_a_recorded_split_comes_before_the_name_and_a_bad_one_is_named():
    assert official_split("c3vd", "c3vd-desc_t4_a", {"split": "train"}) == "train"
    assert official_split("c3vd", "clip-7", {"source": "/raw/trans_t4_b"}) == "test"
    assert official_split("segcol", "segcol-x", {"split": "valid"}) == "val"
    with pytest.raises(InputError, match="clip c3vd-x.*attr split.*holdout"):
        official_split("c3vd", "c3vd-x", {"split": "holdout"})
