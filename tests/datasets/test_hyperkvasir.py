"""Hyper-Kvasir labels and the BBPS filter: exact selections on a label file covering every case
the real one holds, and on the real label file itself."""

from __future__ import annotations

from pathlib import Path

import pytest

from prism.datasets.hyperkvasir import (
    BBPS,
    VideoEntry,
    entries_from,
    folder_category,
    parse_bbps_filter,
    read_label_table,
    read_labels,
    read_video_ids,
    select,
)
from prism.datasets.synthetic.writers import plan_clips
from prism.datasets.synthetic.writers.hyperkvasir import label_csv_text
from prism.core.errors import InputError

# Role k of the synthetic layout (clip k mod 9): category, exact score.
ROLE_LABELS = [("2-3", 2), ("0-1", None), ("2-3", None), ("2-3", None), ("2-3", None), ("0-1", 1), ("2-3", 3),
               ("0-1", None), ("0-1", 0)]


@pytest.fixture(scope="module")
def synthetic_labels(tmp_path_factory):
    """The synthetic layout's label file and videos for 9 clips (every label case), without rendering."""
    planned = plan_clips("hyperkvasir", 9, 1, (64, 48), seed=3)
    path = tmp_path_factory.mktemp("hk") / "video-labels.csv"
    path.write_bytes(label_csv_text(planned, seed=3).encode())
    videos = {clip.uuid: Path("/raw/labeled-videos") / clip.video_path for clip in planned}
    return path, videos, [clip.uuid for clip in planned]


def test_labels_give_category_and_exact_score_of_every_case(synthetic_labels):
    path, videos, uuids = synthetic_labels
    entries, notes = entries_from(videos, read_labels(path))
    by_id = {e.uuid: e.bbps for e in entries}
    for k, uuid in enumerate(uuids):
        category, score = ROLE_LABELS[k]
        assert (by_id[uuid].category, by_id[uuid].score) == (category, score), k
    # Role 3 has no row: its category comes from its folder, and the user is told.
    assert by_id[uuids[3]].source == "folder" and uuids[3] in notes[0]
    assert by_id[uuids[2]].source == "labels"  # the cecum video: BBPS in Finding 2


@pytest.mark.parametrize("text, kept_roles, dropped", [
    ("2-3", {0, 2, 3, 4, 6}, 0),
    ("0-1", {1, 5, 7, 8}, 0),
    ("0-3", set(range(9)), 0),
    ("2", {0}, 3),
    ("3", {6}, 3),
    ("2,3", {0, 6}, 3),
    ("0", {8}, 2),
    ("1-2", {0, 5}, 5),
    ("0-1,3", {1, 5, 6, 7, 8}, 3),
])
def test_bbps_filter_keeps_exactly_the_expected_videos(synthetic_labels, text, kept_roles, dropped):
    path, videos, uuids = synthetic_labels
    entries, _ = entries_from(videos, read_labels(path))
    selection = select(entries, parse_bbps_filter(text))
    assert {e.uuid for e in selection.kept} == {uuids[k] for k in kept_roles}
    assert selection.dropped_no_score == dropped
    if dropped:
        assert selection.notes[-1].endswith(f", dropped {dropped} whose exact BBPS score is not known")


@pytest.mark.parametrize("text, note", [
    ("2-3", "--bbps 2-3: kept 5 of 9 videos, left out 4 of other BBPS scores"),
    ("2", "--bbps 2: kept 1 of 9 videos, left out 5 of other BBPS scores, dropped 3 whose exact BBPS score "
          "is not known"),
    ("0-3", "--bbps 0-3: kept 9 of 9 videos"),
])
def test_bbps_filter_says_how_many_videos_it_kept_and_left_out(synthetic_labels, text, note):
    path, videos, _ = synthetic_labels
    entries, _ = entries_from(videos, read_labels(path))
    assert select(entries, parse_bbps_filter(text)).notes == (note,)


@pytest.mark.parametrize("text", ["4", "3-2", "x", "", "2-", "-1", "2,,3", "0-4"])
def test_bad_bbps_filters_are_clear_errors(text):
    with pytest.raises(InputError, match="--bbps"):
        parse_bbps_filter(text)


def test_descending_range_error_suggests_the_ascending_one():
    with pytest.raises(InputError, match="did you mean 2-3"):
        parse_bbps_filter("3-2")


def test_label_file_without_a_required_column_names_the_file_and_column(tmp_path):
    path = tmp_path / "video-labels.csv"
    path.write_text("Video file,Organ,Finding 1,Classification 1,Detailed description of finding\r\n"
                    "abc,Lower GI,BBPS 2-3,Quality of mucosal views,BBPS 2\r\n")
    with pytest.raises(InputError, match=r"video-labels.csv: missing column\(s\) \['Finding 2'\]"):
        read_labels(path)


def test_score_outside_its_category_is_ignored(tmp_path):
    path = tmp_path / "video-labels.csv"
    path.write_text("Video file,Organ,Finding 1,Classification 1,Detailed description of finding,Finding 2,"
                    "Classification 2\nabc,Lower GI,BBPS 0-1,Quality of mucosal views,BBPS 3,,\n")
    assert read_labels(path)["abc"] == BBPS("0-1", None, "labels")


HEADER = "Video file,Organ,Finding 1,Classification 1,Detailed description of finding,Finding 2,Classification 2"


def test_repeated_videos_keep_their_first_label_and_each_oddity_names_its_line(tmp_path, caplog):
    path = tmp_path / "video-labels.csv"
    path.write_text("\ufeff" + HEADER.replace("Organ", " Organ ") + "\r\n"
                    "abc,Lower GI,BBPS 2-3,Quality of mucosal views,BBPS 2,,\r\n"
                    "abc,Lower GI,BBPS 2-3,Quality of mucosal views,BBPS 2,,\r\n"      # the same again: silent
                    "abc,Lower GI,BBPS 0-1,Quality of mucosal views,,,\r\n"            # another label: line 4
                    "  def , Lower GI , bbps 0 - 1 ,Quality, BBPS 1 ,,\r\n"            # spaces, lower case
                    "ghi,Lower GI,cecum,Anatomical landmarks,,BBPS 2-3,Quality\r\n"     # the category in Finding 2
                    ",Lower GI,BBPS 2-3,Quality,,,\r\n"                                # no video id: skipped
                    "xyz,Lower GI,BBPS 0-1,Quality,BBPS 3,,\r\n"                       # score outside: line 8
                    "short,Lower GI,BBPS 2-3\r\n"                                      # missing cells are empty
                    "polyp,Lower GI,polyps,Pathological findings,BBPS 2,,\r\n")        # no BBPS category
    with caplog.at_level("WARNING", logger="prism.datasets.hyperkvasir"):
        labels = read_labels(path)
    assert labels == {"abc": BBPS("2-3", 2, "labels"), "def": BBPS("0-1", 1, "labels"),
                      "ghi": BBPS("2-3", None, "labels"), "xyz": BBPS("0-1", None, "labels"),
                      "short": BBPS("2-3", None, "labels")}
    assert sorted(r.getMessage().replace(f"{path} ", "") for r in caplog.records) == [
        "line 4: video abc labelled twice; keeping the first label",
        "line 8: video xyz has score BBPS 3 outside its category BBPS 0-1; score ignored"]


@pytest.mark.parametrize("rows, message", [
    ("abc,Lower GI,BBPS 2-3,Quality,BBPS 2,,\ndef,Lower GI,BBPS 2-3,Quality,BBPS 2,,,shifted\n",
     r"video-labels.csv: not a table of rows under its header \(.*Expected 7 fields in line 3, saw 8\); "
     r"expected comma-separated rows of one cell per header column"),
    ("abc,Lower GI,BBPS 2-3,Quality,BBPS 2,,,shifted\n",
     r"video-labels.csv: the first row has more cells than the header; expected comma-separated rows"),
    ('abc,Lower GI,"BBPS 2-3,Quality,BBPS 2,,\n', r"video-labels.csv: not a table of rows under its header"),
])
def test_a_row_of_shifted_cells_is_an_error_naming_the_file(tmp_path, rows, message):
    # Read by the column names, a stray comma would label a video from the wrong column.
    path = tmp_path / "video-labels.csv"
    path.write_text(HEADER + "\n" + rows)
    with pytest.raises(InputError, match=message):
        read_labels(path)


def test_empty_or_unreadable_label_files_are_clear_errors(tmp_path):
    path = tmp_path / "video-labels.csv"
    path.write_text("")
    with pytest.raises(InputError, match=r"video-labels.csv: missing column\(s\) \['Video file', 'Finding 1'"):
        read_labels(path)
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="video-labels.csv: cannot read the label file"):
        read_labels(path)
    path.write_text(HEADER + "\r\n")
    assert read_labels(path) == {}


def test_folder_category_reads_the_release_folder_names():
    assert folder_category(Path("x/quality-of-mucosal-view/BBPS-2-3/a.avi")) == "2-3"
    assert folder_category(Path("x/quality-of-mucosal-view/bbps-0-1/a.avi")) == "0-1"
    assert folder_category(Path("x/anatomical-landmarks/cecum/a.avi")) is None


def test_video_list_file_accepts_ids_names_and_comments(tmp_path):
    path = tmp_path / "ids.txt"
    path.write_text("# mine\nabc\n  def.avi  # with extension\n\nsome/folder/ghi.mpg\n")
    assert read_video_ids(str(path)) == ["abc", "def", "ghi"]
    with pytest.raises(InputError, match="--videos"):
        read_video_ids(str(tmp_path / "missing.txt"))


def _real_entries(shared_data):
    path = shared_data / "hyperkvasir" / "video-labels.csv"
    if not path.is_file():
        pytest.skip("real label file absent")
    labels = read_labels(path)
    return labels, [VideoEntry(uuid, None, label) for uuid, label in sorted(labels.items())]


def test_real_label_file_reads_as_a_table_of_374_videos(shared_data):
    path = shared_data / "hyperkvasir" / "video-labels.csv"
    if not path.is_file():
        pytest.skip("real label file absent")
    table = read_label_table(path)
    assert table.shape == (374, 7) and list(table.columns) == HEADER.split(",")
    assert table["Video file"].is_unique and not any((table[c] != table[c].str.strip()).any() for c in table)
    assert (table["Finding 1"].str.startswith("BBPS") | table["Finding 2"].str.startswith("BBPS")).sum() == 66


def test_real_label_file_bbps_rows_match_the_published_counts(shared_data):
    labels, _ = _real_entries(shared_data)
    good = [b for b in labels.values() if b.category == "2-3"]
    poor = [b for b in labels.values() if b.category == "0-1"]
    assert len(good) == 32 and len(poor) == 34
    scores = sorted((b.score is None, b.score) for b in good)
    assert sum(1 for b in good if b.score == 2) == 17 and sum(1 for b in good if b.score == 3) == 8
    assert sum(1 for b in good if b.score is None) == 7 and len(scores) == 32  # 6 + the cecum video


def test_real_bbps_2_3_is_the_papers_31_plus_the_cecum_video(shared_data):
    _, entries = _real_entries(shared_data)
    paper = set((shared_data / "hyperkvasir" / "prism-train-video-ids.txt").read_text().split())
    assert len(paper) == 31
    kept = {e.uuid for e in select(entries, parse_bbps_filter("2-3")).kept}
    assert paper <= kept and len(kept - paper) == 1
    (extra,) = kept - paper
    assert extra == "bd3787db-19c6-41f0-a28e-08b6360ce104"  # Finding 1 cecum, Finding 2 BBPS 2-3


def test_real_videos_paper_gives_exactly_the_31(shared_data):
    _, entries = _real_entries(shared_data)
    paper = set((shared_data / "hyperkvasir" / "prism-train-video-ids.txt").read_text().split())
    selection = select(entries, None, read_video_ids("paper"))
    assert {e.uuid for e in selection.kept} == paper
    both = select(entries, parse_bbps_filter("2-3"), read_video_ids("paper"))
    assert {e.uuid for e in both.kept} == paper and both.notes == ("--bbps 2-3: kept 31 of 31 videos",)
