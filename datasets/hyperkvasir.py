"""Hyper-Kvasir labeled videos: labels, the BBPS filter and the clips to ingest.

Layout (the public release)::

    <root>/labeled-videos/
      video-labels.csv
      lower-gi-tract/quality-of-mucosal-view/BBPS-2-3/<uuid>.avi
      lower-gi-tract/quality-of-mucosal-view/BBPS-0-1/<uuid>.avi
      ...                                   other findings, other folders

BBPS (Boston Bowel Preparation Scale) comes from `video-labels.csv`: the category (`BBPS 0-1`
or `BBPS 2-3`) is `Finding 1` or, for a few videos, `Finding 2`; the exact score, when given,
is `Detailed description of finding` (`BBPS 0` .. `BBPS 3`). A video missing from the CSV takes
its category from its folder (`BBPS-2-3`), without a score, and the enumeration says so. The
file is read as a table (`read_label_table`, pandas: cells by column name, whole columns parsed
at once); a row whose cells do not line up with the header is an error naming the line, since
its labels would come from the wrong columns.

The `--bbps` filter: a category filter (`2-3`, `0-1`, `0-3`) keeps videos of those
categories; an exact-score filter (`2`, `3`, `2,3`, `1-2`) keeps only videos whose score is
known, and reports how many it dropped for lack of one.

No calibration is published: the default camera is the PRISM authors' C3VD-derived pinhole
with radial distortion on the centre square (`hyperkvasir_default_camera`), continued over
the full frame, so the ingest's crop (centre or auto) sees exactly that lens. The authors
undistorted it to `paper_target_pinhole`, the default target of every ingest.

The paper's 31 training videos (`paper_video_ids`) and the order its reference concatenated
them in (`paper_video_order`) are shipped here, `datasets/data/hyperkvasir_paper_*.txt`.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Sequence

from prism.core.cameras._common import check_size
from prism.core.cameras.pinhole import PinholeRadTan
from prism.core.errors import InputError, plural
from prism.datasets.source import VideoClipSource, find_video_files, make_clip_id, shipped_lines

log = logging.getLogger(__name__)

DATASET = "hyperkvasir"
VIDEOS_FOLDER = "labeled-videos"
LABELS_FILE = "video-labels.csv"
CATEGORIES = ("0-1", "2-3")
COL_VIDEO = "Video file"
COL_FINDING_1 = "Finding 1"
COL_DESCRIPTION = "Detailed description of finding"
COL_FINDING_2 = "Finding 2"
REQUIRED_COLUMNS = (COL_VIDEO, COL_FINDING_1, COL_DESCRIPTION, COL_FINDING_2)

# Whole cells (pandas' extract searches: anchored at both ends).
_CATEGORY_TEXT = re.compile(r"^\s*BBPS\s*([0-3])\s*-\s*([0-3])\s*\Z", re.I)
_SCORE_TEXT = re.compile(r"^\s*BBPS\s*([0-3])\s*\Z", re.I)
_FOLDER = re.compile(r"BBPS[-_ ]?([0-3])[-_ ]([0-3])", re.I)


@dataclass(frozen=True)
class BBPS:
    """A video's bowel-preparation label.

    Attributes:
        category: "0-1" or "2-3", or None when the video has no BBPS label.
        score: the exact score 0..3 when known, else None.
        source: where the category came from: "labels" (the CSV), "folder", or None.
    """

    category: str | None
    score: int | None = None
    source: str | None = None

    def to_dict(self) -> dict:
        return {"category": self.category, "score": self.score, "source": self.source}


def read_label_table(path: str | Path):
    """`video-labels.csv` as a pandas DataFrame of strings: one row per video row, header names
    and cells stripped of spaces, an empty or missing cell "" (the index: data rows from 0, so
    row i is on line i + 2 of a file without blank lines).

    Raises:
        InputError: the file is unreadable, not one cell per column, or lacks a required column.
    """
    import io
    import warnings

    import pandas as pd

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read the label file ({exc})") from None

    def read(text: str):
        # pandas drops the extra cells of a first row longer than the header with only a warning
        # (and takes a column as the index without index_col=False): a row whose cells are
        # shifted must be an error, not labels read from the wrong columns.
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)
            return pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False, index_col=False)

    # The header first, on its own line: it names the columns, whatever the rows below hold.
    try:
        header = [str(c).strip() for c in read(text.split("\n", 1)[0]).columns]
    except pd.errors.EmptyDataError:
        header = []
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise InputError(path, f"missing column(s) {missing}; expected a header with {list(REQUIRED_COLUMNS)}")
    expected = "expected comma-separated rows of one cell per header column (a cell holding a comma quoted)"
    try:
        table = read(text)
    except pd.errors.ParserWarning:
        raise InputError(path, f"the first row has more cells than the header; {expected}") from None
    except pd.errors.ParserError as exc:  # "Error tokenizing data. C error: Expected 7 fields in line 3, saw 8"
        raise InputError(path, f"not a table of rows under its header ({str(exc).strip()}); {expected}") from None
    table.columns = header
    return table.fillna("").apply(lambda column: column.str.strip())


def _categories(cells):
    """A column of label cells -> the BBPS category each names ("0-1", "2-3"), else NaN."""
    found = cells.str.extract(_CATEGORY_TEXT)
    category = found[0] + "-" + found[1]
    return category.where(category.isin(CATEGORIES))


def read_labels(path: str | Path) -> dict[str, BBPS]:
    """The BBPS label of every video that has one in `video-labels.csv`.

    Args:
        path: the label file (comma separated, header row, CRLF or LF line ends).

    Returns:
        {video uuid: BBPS} for rows whose Finding 1 or Finding 2 is a BBPS category. A score
        outside its category is ignored, and a video labelled twice keeps its first label
        (each with a warning naming the line).

    Raises:
        InputError: the file is unreadable, malformed or lacks a required column (`read_label_table`).
    """
    import pandas as pd

    path = Path(path)
    table = read_label_table(path)
    # Finding 1 names the category; for a few videos (a landmark first) Finding 2 does.
    category = _categories(table[COL_FINDING_1]).fillna(_categories(table[COL_FINDING_2]))
    rows = pd.DataFrame({"video": table[COL_VIDEO], "category": category,
                         "score": pd.to_numeric(table[COL_DESCRIPTION].str.extract(_SCORE_TEXT)[0])})
    rows = rows[(rows["video"] != "") & rows["category"].notna()]
    low, high = rows["category"].str[0].astype(int), rows["category"].str[2].astype(int)
    outside = rows["score"].notna() & ~rows["score"].between(low, high)
    for line, row in rows[outside].iterrows():
        log.warning("%s line %d: video %s has score BBPS %d outside its category BBPS %s; score ignored",
                    path, line + 2, row["video"], row["score"], row["category"])
    labelled = [(row.Index, row.video, BBPS(row.category, None if pd.isna(row.score) else int(row.score), "labels"))
                for row in rows.assign(score=rows["score"].mask(outside)).itertuples()]
    labels: dict[str, BBPS] = {}
    for line, video, label in labelled:
        if video in labels and labels[video] != label:
            log.warning("%s line %d: video %s labelled twice; keeping the first label", path, line + 2, video)
        labels.setdefault(video, label)
    return labels


@dataclass(frozen=True)
class BBPSFilter:
    """Which videos `--bbps` keeps: those of `categories`, and those whose exact score is in `scores`."""

    text: str
    categories: frozenset[str] = frozenset()
    scores: frozenset[int] = frozenset()

    def keeps(self, label: BBPS) -> bool:
        if label.category is not None and label.category in self.categories:
            return True
        return label.score is not None and label.score in self.scores

    def drops_for_lack_of_score(self, label: BBPS) -> bool:
        """True when the video might match the score filter but its score is unknown."""
        if not self.scores or label.category is None or label.score is not None:
            return False
        if label.category in self.categories:
            return False
        low, high = (int(s) for s in label.category.split("-"))
        return any(low <= s <= high for s in self.scores)


def parse_bbps_filter(text: str) -> BBPSFilter:
    """Parse `--bbps`: comma-separated items, each a score `0`..`3` or a range `a-b` (a <= b).

    A range that is a union of categories (0-1, 2-3, 0-3) filters by category; any other
    range or single number filters by exact score.

    Raises:
        InputError: an item is not a score 0..3 or an ascending range of them.
    """
    categories: set[str] = set()
    scores: set[int] = set()
    items = [item.strip() for item in str(text).split(",")]
    if not text or not all(items):
        raise InputError("--bbps", f"expected e.g. 2-3, 0-1, 2, 3 or 2,3; got {text!r}")
    for item in items:
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", item)
        if not m:
            raise InputError("--bbps", f"{item!r} is not a BBPS score (0-3) or range (e.g. 2-3)")
        low = int(m.group(1))
        high = int(m.group(2)) if m.group(2) is not None else None
        for value in (low, high):
            if value is not None and not 0 <= value <= 3:
                raise InputError("--bbps", f"{item!r}: BBPS scores are 0 to 3")
        if high is None:
            scores.add(low)
            continue
        if high < low:
            raise InputError("--bbps", f"{item!r}: a range goes from low to high (did you mean {high}-{low}?)")
        spanned = [c for c in CATEGORIES if low <= int(c[0]) and int(c[2]) <= high]
        if spanned and min(int(c[0]) for c in spanned) == low and max(int(c[2]) for c in spanned) == high:
            categories.update(spanned)
        else:
            scores.update(range(low, high + 1))
    return BBPSFilter(str(text), frozenset(categories), frozenset(scores))


@dataclass(frozen=True)
class HyperKvasirClip(VideoClipSource):
    """A Hyper-Kvasir video; `camera` None means the paper's default camera on the centre square."""

    def camera_for(self, width: int, height: int) -> Any:
        if self.camera is not None:
            return super().camera_for(width, height)
        return default_camera(width, height)


_UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def hyperkvasir_default_camera(side: int = 288) -> PinholeRadTan:
    """The C3VD-derived camera the PRISM authors used to undistort Hyper-Kvasir.

    It is given on the 288x288 centre-square crop (fx 213.95, fy 213.84, cx 142.21,
    cy 146.06, k1 -0.42234, k2 0.10654) and rescaled to a square crop of `side` pixels
    with the pixel-centre convention of `scaled`, so that resizing the image and rescaling
    the camera commute.
    """
    base = PinholeRadTan(288, 288, 213.95, 213.84, 142.21, 146.06, k1=-0.42234, k2=0.10654)
    if side == 288:
        return base
    check_size("hyperkvasir_default_camera", side, side)
    return base.scaled(side / 288, side / 288)


# The PRISM authors' undistorted K on the 288x288 crop (184.99, 184.36, 138.94, 152.59) / 288.
PAPER_TARGET_NORMALISED = {"fx": 0.64231, "fy": 0.64013, "cx": 0.48242, "cy": 0.52984}


def paper_target_pinhole(size: int = 288, height: int | None = None) -> PinholeRadTan:
    """The distortion-free pinhole the PRISM authors used, for a `size` x `size` image.

    fx, cx are the normalised values times the width and fy, cy times the height, as with
    any normalised K; at 288 this is exactly the authors' K (184.99, 184.36, 138.94, 152.59).
    A target camera is a choice, not a measurement, so this plain product is the definition
    (unlike a measured camera, which is rescaled with the pixel-centre convention).

    Args:
        size: image width, pixels (and height unless `height` is given).
        height: image height, pixels (defaults to `size`).
    """
    width = size
    height = size if height is None else height
    n = PAPER_TARGET_NORMALISED
    return PinholeRadTan(width, height, n["fx"] * width, n["fy"] * height, n["cx"] * width, n["cy"] * height)



def default_camera(width: int, height: int):
    """The paper's Hyper-Kvasir camera on the centred square of side min(W, H), over the full frame."""
    side = min(width, height)
    square = hyperkvasir_default_camera(side)
    x0, y0 = (width - side) // 2, (height - side) // 2
    return PinholeRadTan(width, height, square.fx, square.fy, square.cx + x0, square.cy + y0,
                         k1=square.k1, k2=square.k2, p1=square.p1, p2=square.p2, k3=square.k3)


@dataclass(frozen=True)
class VideoEntry:
    """A video found on disk (or only in the labels), with its label."""

    uuid: str
    path: Path | None
    bbps: BBPS


@dataclass(frozen=True)
class Selection:
    """The outcome of selecting videos: what is kept, and what the user should be told."""

    kept: tuple[VideoEntry, ...]
    notes: tuple[str, ...] = field(default=())
    dropped_no_score: int = 0


def folder_category(path: Path) -> str | None:
    """The BBPS category a video's folder names (`.../BBPS-2-3/x.avi` -> "2-3"), or None."""
    for part in reversed(path.parent.parts):
        m = _FOLDER.fullmatch(part)
        if m and f"{m.group(1)}-{m.group(2)}" in CATEGORIES:
            return f"{m.group(1)}-{m.group(2)}"
    return None


def find_videos(root: Path) -> tuple[dict[str, Path], list[str]]:
    """Every video under `<root>/labeled-videos/` (or under `root` when it is that folder), by
    uuid, and a line for each entry skipped (`find_video_files`; the label file is expected).

    Raises:
        InputError: no such folder, or two videos with the same uuid.
    """
    folder = root / VIDEOS_FOLDER if (root / VIDEOS_FOLDER).is_dir() else root
    if not folder.is_dir():
        raise InputError(root, f"no such folder; expected the Hyper-Kvasir release with {VIDEOS_FOLDER}/")
    found: dict[str, Path] = {}
    videos, skipped = find_video_files(folder, expected=lambda path: path.name == LABELS_FILE)
    for path in videos:
        if path.stem in found:
            raise InputError(path, f"a second video with id {path.stem} (the first: {found[path.stem]})")
        found[path.stem] = path
    return found, skipped


def labels_path(root: Path) -> Path:
    """Where the label file is: `<root>/labeled-videos/video-labels.csv` (or `<root>/video-labels.csv`)."""
    for candidate in (root / VIDEOS_FOLDER / LABELS_FILE, root / LABELS_FILE):
        if candidate.is_file():
            return candidate
    return root / VIDEOS_FOLDER / LABELS_FILE


def entries_from(videos: dict[str, Path], labels: dict[str, BBPS]) -> tuple[list[VideoEntry], list[str]]:
    """Label every video: from the CSV, else from its folder. Returns the entries and notes."""
    entries, from_folder, unlabelled = [], [], 0
    for uuid, path in sorted(videos.items()):
        label = labels.get(uuid)
        folder = folder_category(path)
        if label is None:
            if folder is not None:
                label = BBPS(folder, None, "folder")
                from_folder.append(uuid)
            else:
                label = BBPS(None)
                unlabelled += 1
        elif folder is not None and folder != label.category:
            log.warning("%s: the label file says BBPS %s, its folder BBPS %s; using the label file",
                        path, label.category, folder)
        entries.append(VideoEntry(uuid, path, label))
    notes = []
    if from_folder:
        notes.append(f"{plural(len(from_folder), 'video')} not in {LABELS_FILE}, BBPS category taken from the folder "
                     f"(no score): {', '.join(from_folder)}")
    return entries, notes


def select(entries: Sequence[VideoEntry], bbps: BBPSFilter | None = None,
           video_ids: Iterable[str] | None = None) -> Selection:
    """Apply `--videos` and `--bbps` to labelled videos.

    Args:
        entries: the videos (see `entries_from`).
        bbps: the BBPS filter, or None to keep every video.
        video_ids: keep only these ids (the paper's list, a file), or None.
    """
    notes: list[str] = []
    kept = list(entries)
    if video_ids is not None:
        wanted = list(dict.fromkeys(video_ids))
        present = {e.uuid for e in kept}
        missing = [v for v in wanted if v not in present]
        if missing:
            notes.append(f"{len(missing)} of the {plural(len(wanted), 'listed video')} not found: {', '.join(missing)}")
        wanted_set = set(wanted)
        kept = [e for e in kept if e.uuid in wanted_set]
    dropped = 0
    if bbps is not None:
        dropped = sum(1 for e in kept if not bbps.keeps(e.bbps) and bbps.drops_for_lack_of_score(e.bbps))
        before = len(kept)
        kept = [e for e in kept if bbps.keeps(e.bbps)]
        # How many the filter left out, and why: otherwise "2 clips" gives no hint that the
        # folder held more videos.
        note = f"--bbps {bbps.text}: kept {len(kept)} of {plural(before, 'video')}"
        other = before - len(kept) - dropped
        if other:
            note += f", left out {other} of other BBPS scores"
        if dropped:
            note += f", dropped {dropped} whose exact BBPS score is not known"
        notes.append(note)
    return Selection(tuple(kept), tuple(notes), dropped)


def read_video_ids(spec: str) -> list[str]:
    """`--videos`: `paper` (the 31 videos the PRISM paper trained on) or a file of ids, one a line.

    Lines may hold a uuid, a file name or a path (the stem is the id); `#` starts a comment.

    Raises:
        InputError: the file is missing or empty, or the paper's list is not installed.
    """
    if spec == "paper":
        return list(paper_video_ids())
    path = Path(spec)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError("--videos", f"{path}: cannot read the video list ({exc.strerror or exc}); "
                                     "expected a file of video ids or 'paper'") from None
    ids = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            ids.append(Path(line).stem if ("/" in line or "." in line) else line)
    if not ids:
        raise InputError(path, "the video list holds no ids")
    return ids


@lru_cache(maxsize=None)
def paper_video_ids() -> tuple[str, ...]:
    """The 31 Hyper-Kvasir video ids (uuids, sorted) of the PRISM paper's training set."""
    return tuple(shipped_lines("hyperkvasir_paper_videos.txt"))


@lru_cache(maxsize=None)
def paper_video_order() -> tuple[str, ...]:
    """The paper's 31 videos in the order its reference concatenated them for the frame-level split."""
    order = tuple(shipped_lines("hyperkvasir_paper_order.txt"))
    # Both files ship together; a mismatch is a packaging bug worth failing loudly on.
    if sorted(order) != sorted(paper_video_ids()):
        raise InputError("hyperkvasir_paper_order.txt", "does not hold the same ids as hyperkvasir_paper_videos.txt")
    return order


def video_id(name: str) -> str | None:
    """The Hyper-Kvasir uuid inside `name` (a clip id or a source path), or None."""
    match = _UUID.search(name.lower())
    return match.group(0) if match else None


def enumerate_clips(root: str | Path, bbps: str | None = None, videos: str | None = None,
                    camera: Any = None) -> tuple[list[HyperKvasirClip], list[str]]:
    """The Hyper-Kvasir clips to ingest, and notes for the user.

    Args:
        root: the release folder (holding `labeled-videos/`).
        bbps: the `--bbps` filter text, or None for every video.
        videos: `--videos` (`paper` or a file of ids), or None.
        camera: a camera overriding the paper's default (full-frame calibration), or None.

    Raises:
        InputError: no videos folder, a bad label file, or a bad filter.
    """
    root = Path(root)
    bbps_filter = parse_bbps_filter(bbps) if bbps is not None else None
    wanted = read_video_ids(videos) if videos is not None else None
    found, notes = find_videos(root)
    path = labels_path(root)
    if path.is_file():
        labels = read_labels(path)
    else:
        labels = {}
        notes.append(f"{path}: no label file; BBPS categories taken from the folders")
    entries, label_notes = entries_from(found, labels)
    notes += label_notes
    selection = select(entries, bbps_filter, wanted)
    notes += list(selection.notes)
    clips = [
        HyperKvasirClip(
            clip_id=make_clip_id(DATASET, e.uuid),
            dataset=DATASET,
            path=e.path,
            camera=camera,
            metadata={"bbps": e.bbps.to_dict(), "video_id": e.uuid},
        )
        for e in selection.kept
    ]
    return clips, notes
