"""Split schemes: whole videos per split, the paper's frame-level rule exactly, datasets' own splits."""

from __future__ import annotations

import numpy as np
import pytest

from prism.datasets.hyperkvasir import paper_video_order
from prism.core.errors import InputError
from prism.samplers.clips import ClipInfo
from prism.samplers.splits import (
    assign_splits,
    dataset_split,
    prism_split,
    prism_split_sizes,
    video_split,
)


def _clip(clip_id: str, n: int, dataset: str = "hyperkvasir", **kwargs) -> ClipInfo:
    return ClipInfo(clip_id=clip_id, dataset=dataset, n_frames=n, **kwargs)


def _split_of_frames(assignment) -> dict[tuple[str, int], str]:
    owner = {}
    for split, parts in assignment.parts.items():
        for clip_id, part in parts.items():
            for t in part.frames.tolist():
                assert (clip_id, t) not in owner, "a frame in two splits"
                owner[(clip_id, t)] = split
    return owner


# --- video ---------------------------------------------------------------------------------------


def test_video_scheme_never_puts_one_video_in_two_splits():
    # 40 videos of 1-3 clips each (a video cut into several clips), in two datasets.
    clips = []
    for v in range(40):
        for part in range(1 + v % 3):
            dataset = "hyperkvasir" if v % 2 else "endomapper"
            clips.append(_clip(f"v{v}_p{part}", 10 + v, dataset, video=f"/raw/video{v}.avi"))
    for seed in range(5):
        assignment = video_split(clips, seed=seed)
        split_of_video: dict[str, set[str]] = {}
        for split, parts in assignment.parts.items():
            for clip_id in parts:
                video = next(c.video for c in clips if c.clip_id == clip_id)
                split_of_video.setdefault(video, set()).add(split)
        assert all(len(s) == 1 for s in split_of_video.values())
        assert len(split_of_video) == 40  # every video assigned
        # Every clip is wholly in its split.
        for parts in assignment.parts.values():
            for clip_id, part in parts.items():
                n = next(c.n_frames for c in clips if c.clip_id == clip_id)
                assert part.frames.tolist() == list(range(n)) and part.extent == n


def test_video_scheme_gives_each_dataset_its_shares_and_depends_only_on_the_seed():
    clips = [_clip(f"c{i}", 20, "c3vd" if i < 22 else "hyperkvasir") for i in range(53)]
    a, b = video_split(clips, seed=3), video_split(list(reversed(clips)), seed=3)
    assert {s: sorted(p) for s, p in a.parts.items()} == {s: sorted(p) for s, p in b.parts.items()}
    for dataset, n in (("c3vd", 22), ("hyperkvasir", 31)):
        counts = {s: sum(1 for c in a.parts[s] if (int(c[1:]) < 22) == (dataset == "c3vd")) for s in a.parts}
        assert counts["test"] == round(n * 0.1 + 1e-9) and counts["val"] == round(n * 0.1 + 1e-9)
        assert counts["train"] == n - counts["test"] - counts["val"]
    other = video_split(clips, seed=4)
    assert {s: sorted(p) for s, p in other.parts.items()} != {s: sorted(p) for s, p in a.parts.items()}


def test_video_scheme_with_three_videos_gives_one_to_each_split_and_keeps_train_nonempty():
    three = video_split([_clip(f"c{i}", 5) for i in range(3)])
    assert {s: len(p) for s, p in three.parts.items()} == {"train": 1, "val": 1, "test": 1}
    two = video_split([_clip(f"c{i}", 5) for i in range(2)])
    assert {s: len(p) for s, p in two.parts.items()} == {"train": 2, "val": 0, "test": 0}


# --- prism ---------------------------------------------------------------------------------------


def test_prism_split_sizes_reproduce_the_papers_frame_counts():
    assert prism_split_sizes(19649) == (16976, 1887, 786)
    assert prism_split_sizes(0) == (0, 0, 0)
    assert prism_split_sizes(1) == (0, 0, 1)  # 4% of one frame rounds up to that frame


def _reference_rule(lengths: list[int]) -> dict[tuple[int, int], str]:
    """The paper's preparation written out independently, frame by frame.

    Each video: delete frames above index 926, then use frames 1 .. last-1. Concatenate,
    take the last 4% (rounded up) as test, then the last 10% (rounded up) of the rest as val.
    """
    frames = []
    for v, n in enumerate(lengths):
        on_disk = list(range(min(n, 927)))
        frames += [(v, t) for t in on_disk[1:-1]]
    total = len(frames)
    n_test = -(-total * 4 // 100)  # ceil(4% of total)
    rest = total - n_test
    n_val = -(-rest * 10 // 100)  # ceil(10% of the rest)
    split = {}
    for i, key in enumerate(frames):
        split[key] = "train" if i < rest - n_val else "val" if i < rest else "test"
    return split


@pytest.mark.parametrize("lengths", [[400, 1200, 927, 928, 3, 2, 1, 660], [926, 5000, 17, 300], [50] * 7, [2000]])
def test_prism_scheme_follows_the_reference_rule_on_assorted_lengths(lengths):
    clips = [_clip(f"clip{v:02d}", n) for v, n in enumerate(lengths)]  # ids sort in list order
    got = _split_of_frames(prism_split(clips))
    expected = {(f"clip{v:02d}", t): s for (v, t), s in _reference_rule(lengths).items()}
    assert got == expected


def test_prism_scheme_keeps_neighbours_inside_the_capped_clip():
    (part,) = prism_split([_clip("long", 1500)]).parts["train"].values()
    assert part.extent == 927  # frames 0..926 existed on the reference's disk
    assert part.frames[0] == 1


def test_prism_cap_is_on_the_source_frame_index():
    # A clip whose stored frames are every second source frame: index 926 is stored frame 463.
    clip = _clip("sub", 600, frame_index=np.arange(0, 1200, 2))
    kept = np.concatenate([p.frames for parts in prism_split([clip]).parts.values() for p in parts.values()])
    assert kept.min() == 1 and kept.max() == 462 and len(kept) == 462


def test_prism_scheme_reproduces_the_papers_split_boundaries():
    # Frame counts consistent with the paper's published split: 19,649 kept frames.
    order = paper_video_order()
    special = {
        "46e2df1d-9fb9-4fc0-b09e-0b90899350d7": 616,  # frames 1-614 kept
        "8ca9db2d-4ccc-4b15-bf80-60198b86b047": 700,
        "f4e1327e-f634-4768-90eb-f42e38f525b5": 635,  # 698 + 633 = 1331 kept
        "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab": 404,  # frames 1-402
        "da5d2629-3a74-4ec0-9ace-57dbc6ebddad": 537,  # frames 1-535
        "baa6b87a-ff86-4306-9be2-c518956ae4ee": 247,  # frames 1-245
    }
    train_only = [v for v in order if v not in special]
    assert len(train_only) == 25
    # 25 videos holding 16,522 kept frames, some longer than the 927-frame cap.
    raw = [1500, 2400] + [662] * 22 + [0]
    kept = [min(n, 927) - 2 for n in raw[:-1]]
    raw[-1] = 16522 - sum(kept) + 2
    lengths = dict(zip(train_only, raw)) | special
    # Store clip ids carry a prefix and arrive sorted, not in the paper's order.
    clips = [_clip(f"hk_{v}", n) for v, n in sorted(lengths.items())]
    assignment = prism_split(clips)
    sizes = {s: sum(len(p.frames) for p in parts.values()) for s, parts in assignment.parts.items()}
    assert sizes == {"train": 16976, "val": 1887, "test": 786}

    def frames(split, video):
        part = assignment.parts[split].get(f"hk_{video}")
        return (int(part.frames[0]), int(part.frames[-1])) if part is not None else None

    straddling = "46e2df1d-9fb9-4fc0-b09e-0b90899350d7"
    assert frames("train", straddling) == (1, 454) and frames("val", straddling) == (455, 614)
    assert frames("val", "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab") == (1, 396)
    assert frames("test", "07bbedb7-1d45-4655-9ccd-aeb28a2c4bab") == (397, 402)
    assert frames("test", "da5d2629-3a74-4ec0-9ace-57dbc6ebddad") == (1, 535)
    assert frames("test", "baa6b87a-ff86-4306-9be2-c518956ae4ee") == (1, 245)
    assert set(assignment.parts["val"]) == {f"hk_{v}" for v in (straddling, *list(special)[1:4])}
    assert len(set(assignment.parts["train"]) | set(assignment.parts["val"])) == 29  # as the paper's files


# --- dataset -------------------------------------------------------------------------------------


def test_dataset_scheme_uses_recorded_splits_and_c3vd_canonical_names():
    clips = [
        _clip("segcol_Seq_003_35920", 40, "segcol", split="train"),
        _clip("segcol_Seq_011_100", 40, "segcol", split="valid"),
        _clip("c3vd_cecum_t4_b", 425, "c3vd"),  # no attr: the canonical split names it test
        _clip("c3vd_trans_t4_a", 382, "c3vd"),
        _clip("c3vd_cecum_t1_a", 276, "c3vd", split="train"),
        _clip("video_x", 100, "videos"),
    ]
    assignment = dataset_split(clips)
    assert sorted(assignment.parts["train"]) == ["c3vd_cecum_t1_a", "segcol_Seq_003_35920"]
    assert sorted(assignment.parts["val"]) == ["c3vd_trans_t4_a", "segcol_Seq_011_100"]
    assert sorted(assignment.parts["test"]) == ["c3vd_cecum_t4_b"]
    assert list(assignment.unassigned) == ["video_x"]


def test_dataset_scheme_rejects_an_unknown_split_name():
    with pytest.raises(InputError, match="clip odd.*'holdout'"):
        dataset_split([_clip("odd", 10, "x", split="holdout")])


def test_all_is_the_union_of_the_three_splits_and_unknown_schemes_are_rejected():
    clips = [_clip(f"c{i:02d}", n) for i, n in enumerate([300, 120, 80])]
    assignment = assign_splits(clips, "prism")
    union = assignment.for_split("all")
    assert sum(len(p.frames) for p in union.values()) == 298 + 118 + 78
    with pytest.raises(InputError, match="--scheme"):
        assign_splits(clips, "random")
    with pytest.raises(InputError, match="--split"):
        assignment.for_split("holdout")


# --- official splits under every scheme (issue 16, section 1) -------------------------------------


def _with_official_splits() -> list[ClipInfo]:
    """C3VD's test cecum_t4_b and train cecum_t1_a by name, SegCol's recorded train/valid, and
    enough Hyper-Kvasir-like videos without a split for the video hash to fill all three splits."""
    return [
        _clip("c3vd_cecum_t4_b", 40, "c3vd"),
        _clip("c3vd_cecum_t1_a", 30, "c3vd"),
        _clip("segcol_Seq_011_100", 20, "segcol", split="valid"),
        _clip("segcol_Seq_003_35920", 20, "segcol", split="train"),
    ] + [_clip(f"hk{i}", 30) for i in range(10)]


def _split_of_clips(assignment) -> dict[str, set[str]]:
    owner: dict[str, set[str]] = {}
    for split, parts in assignment.parts.items():
        for clip_id in parts:
            owner.setdefault(clip_id, set()).add(split)
    return owner


@pytest.mark.parametrize("scheme", ["video", "prism", "dataset"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_official_splits_hold_under_every_scheme_and_seed(scheme, seed):
    clips = _with_official_splits()
    owner = _split_of_clips(assign_splits(clips, scheme, seed=seed))
    assert owner["c3vd_cecum_t4_b"] == {"test"}
    assert owner["c3vd_cecum_t1_a"] == {"train"}
    assert owner["segcol_Seq_011_100"] == {"val"}
    assert owner["segcol_Seq_003_35920"] == {"train"}
    if scheme != "dataset":  # the scheme's own rule still places the clips without a split
        assert {s for c in clips if c.dataset == "hyperkvasir" for s in owner[c.clip_id]} == {"train", "val", "test"}


def test_a_c3vd_test_sequence_keeps_its_split_whole_under_prism():
    # The prism rule cuts by frame position; an official test clip must not lend frames to train.
    assignment = assign_splits(_with_official_splits(), "prism")
    part = assignment.parts["test"]["c3vd_cecum_t4_b"]
    assert part.frames.tolist() == list(range(40)) and part.extent == 40


def test_the_video_hash_would_have_put_the_test_sequence_elsewhere():
    # The same clips without their official split: the hash sends cecum_t4_b out of test for some
    # seed, which is what the rule above prevents (else the test would pin nothing).
    clips = [_clip(c.clip_id, c.n_frames, "videos") if c.dataset == "c3vd" else c for c in _with_official_splits()]
    owners = [_split_of_clips(assign_splits(clips, "video", seed=seed))["c3vd_cecum_t4_b"] for seed in range(4)]
    assert any(o != {"test"} for o in owners)


@pytest.mark.parametrize("scheme", ["video", "prism"])
def test_allow_test_clips_in_train_lets_the_scheme_place_official_test_clips_only(scheme):
    clips = _with_official_splits()
    placed = set()
    for seed in range(6):
        assignment = assign_splits(clips, scheme, seed=seed, allow_test_clips_in_train=True)
        owner = _split_of_clips(assignment)
        placed |= owner["c3vd_cecum_t4_b"]
        # Official train and val clips keep theirs.
        assert owner["c3vd_cecum_t1_a"] == {"train"} and owner["segcol_Seq_011_100"] == {"val"}
        assert "1 clip of its official test split (--allow-test-clips-in-train)" in assignment.rules["c3vd"]
    assert "train" in placed


def test_allow_test_clips_in_train_changes_nothing_under_the_dataset_scheme():
    assignment = assign_splits(_with_official_splits(), "dataset", allow_test_clips_in_train=True)
    assert _split_of_clips(assignment)["c3vd_cecum_t4_b"] == {"test"}


def test_rules_say_per_dataset_which_rule_gave_its_split():
    video = assign_splits(_with_official_splits(), "video", seed=5)
    assert video.rules == {
        "c3vd": "official split (2 clips)",
        "hyperkvasir": "video hash, seed 5 (10 clips without an official split)",
        "segcol": "official split (2 clips)",
    }
    prism = assign_splits(_with_official_splits() + [_clip("c3vd_x", 10, "c3vd")], "prism")
    assert prism.rules["c3vd"] == "official split (2 clips); prism frame-level rule (1 clip without an official split)"
    dataset = assign_splits(_with_official_splits(), "dataset")
    assert dataset.rules["hyperkvasir"] == "none recorded (10 clips left out)"
    assert dataset.rules["c3vd"] == "official split (2 clips)"
    allowed = assign_splits(_with_official_splits(), "video", allow_test_clips_in_train=True)
    assert allowed.rules["c3vd"] == (
        "official split (1 clip); video hash, seed 0 for 1 clip of its official test split (--allow-test-clips-in-train)"
    )
