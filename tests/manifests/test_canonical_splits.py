"""Canonical split definitions shipped as package data: the C3VD split and the paper's video list."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from prism.datasets.c3vd import sequence_in as c3vd_sequence_name, paper_split as c3vd_split
from prism.datasets.hyperkvasir import video_id as hyperkvasir_video_id, paper_video_ids, paper_video_order
from prism.manifests.splits import canonical_split, normalise_split
from prism.core.errors import InputError


def test_c3vd_split_is_the_papers_15_3_4_split():
    split = c3vd_split()
    assert len(split) == 22
    assert sorted(s for s, v in split.items() if v == "test") == ["cecum_t4_b", "desc_t4_a", "sigmoid_t3_b", "trans_t4_b"]
    assert sorted(s for s, v in split.items() if v == "val") == ["cecum_t4_a", "sigmoid_t3_a", "trans_t4_a"]
    assert sum(v == "train" for v in split.values()) == 15


def test_c3vd_clip_names_are_matched_to_their_sequence():
    assert c3vd_sequence_name("c3vd_sigmoid_t3_b") == "sigmoid_t3_b"
    assert c3vd_sequence_name("/data/C3VD/trans_t4_b_under_review") == "trans_t4_b"
    assert canonical_split("c3vd", "c3vd-desc_t4_a") == "test"
    assert canonical_split("c3vd", "unknown") is None
    assert canonical_split("hyperkvasir", "cecum_t4_b") is None


def test_paper_videos_are_31_unique_uuids_and_the_order_is_a_permutation_of_them():
    ids = paper_video_ids()
    assert len(ids) == 31 == len(set(ids))
    assert all(re.fullmatch(r"[0-9a-f]{8}(-[0-9a-f]{4}){3}-[0-9a-f]{12}", i) for i in ids)
    assert sorted(paper_video_order()) == sorted(ids)
    # The reference's split ends with the videos that straddle val/test and the test-only ones.
    assert paper_video_order()[-3:] == (
        "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab",
        "da5d2629-3a74-4ec0-9ace-57dbc6ebddad",
        "baa6b87a-ff86-4306-9be2-c518956ae4ee",
    )


def test_paper_videos_match_the_published_list(shared_data: Path):
    published = (shared_data / "hyperkvasir" / "prism-train-video-ids.txt").read_text().split()
    assert sorted(published) == sorted(paper_video_ids())


def test_split_names_are_normalised():
    assert [normalise_split(n) for n in ("train", "valid", "Validation", "test", None)] == ["train", "val", "val", "test", None]
    with pytest.raises(InputError, match="holdout"):
        normalise_split("holdout")
    assert hyperkvasir_video_id("hk_07BBEDB7-1d45-4655-9ccd-aeb28a2c4bab_part2") == "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab"
