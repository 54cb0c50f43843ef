"""The splits shipped with the datasets (datasets/data/): C3VD's paper split and the paper's videos."""

from __future__ import annotations

import re
from pathlib import Path

from prism.datasets import c3vd, hyperkvasir


def test_c3vd_split_is_the_papers_15_3_4_split():
    split = c3vd.paper_split()
    assert len(split) == 22
    assert sorted(s for s, v in split.items() if v == "test") == ["cecum_t4_b", "desc_t4_a", "sigmoid_t3_b", "trans_t4_b"]
    assert sorted(s for s, v in split.items() if v == "val") == ["cecum_t4_a", "sigmoid_t3_a", "trans_t4_a"]
    assert sum(v == "train" for v in split.values()) == 15


def test_c3vd_clip_names_are_matched_to_their_sequence():
    assert c3vd.sequence_in("c3vd_sigmoid_t3_b") == "sigmoid_t3_b"
    assert c3vd.sequence_in("/data/C3VD/trans_t4_b_under_review") == "trans_t4_b"
    assert c3vd.canonical_split("c3vd-desc_t4_a") == "test" and c3vd.canonical_split("unknown") is None
    # The adapter's rule for its own sequences: an unlisted one is train.
    assert c3vd.split_of("cecum_t4_b_under_review") == "test" and c3vd.split_of("cecum_t9_z") == "train"


def test_paper_videos_are_31_unique_uuids_and_the_order_is_a_permutation_of_them():
    ids = hyperkvasir.paper_video_ids()
    assert len(ids) == 31 == len(set(ids))
    assert all(re.fullmatch(r"[0-9a-f]{8}(-[0-9a-f]{4}){3}-[0-9a-f]{12}", i) for i in ids)
    assert sorted(hyperkvasir.paper_video_order()) == sorted(ids)
    # The reference's split ends with the videos that straddle val/test and the test-only ones.
    assert hyperkvasir.paper_video_order()[-3:] == (
        "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab",
        "da5d2629-3a74-4ec0-9ace-57dbc6ebddad",
        "baa6b87a-ff86-4306-9be2-c518956ae4ee",
    )
    assert hyperkvasir.read_video_ids("paper") == list(ids)


def test_paper_videos_match_the_published_list(shared_data: Path):
    published = (shared_data / "hyperkvasir" / "prism-train-video-ids.txt").read_text().split()
    assert sorted(published) == sorted(hyperkvasir.paper_video_ids())


def test_a_hyperkvasir_video_id_is_found_in_a_clip_name_in_lower_case():
    assert hyperkvasir.video_id("hk_07BBEDB7-1d45-4655-9ccd-aeb28a2c4bab_part2") == "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab"
    assert hyperkvasir.video_id("c3vd-cecum_t1_a") is None
