"""How a camera moves along its path: C3VD-like speed, pauses, withdrawals, turns and roll.

`make_path` without a style moves at one constant speed (the Hyper-Kvasir and SegCol clips,
and every path of earlier versions). A `PathStyle` makes it move the way the real C3VD
camera moves. Where each figure comes from:

- Measured on the real `cecum_t1_a/pose.txt` (276 frames, column-major camera-to-world, mm;
  `path_stats.trajectory_stats` computes these, `tests/datasets/test_synthetic_paths.py`
  checks them on the file): 54.7 mm of travel, mean step 0.20 mm (hence the default mean
  speed 0.2 mm a frame), median 0.17, 5th-95th percentile 0.05-0.43, largest 0.70 mm; a
  step departs from the mean of the 9 frames around it by 11% (median): `JITTER`; the
  optical axis turns 6.5 degrees between the first and last frame; roll about it 0.6
  degrees; 5.8% of the steps go backwards along the optical axis.
- C3VD's published facts (`../shared/reference/datasets.md`): 22 sequences of 61 to 1142
  frames, most of them 194-765 (the writer uses each name's real count, clamped to 250-800);
  frames are consecutive at 29.97 fps; the four colon segments (cecum, descending, sigmoid,
  transverse) of the phantom, of which the cecum is the straightest.
- The issue that asked for these paths (issue 17): speeds of 0.1-0.7 mm a frame
  (`SPEED_RANGE`, the measured range without its slowest 5%, at the measured mean 0.2), heading changes of 5-60
  degrees over a sequence (cecum_t1_a's 6.5 is the only one measured here; the sigmoid and
  flexures curve more), roll about the view axis, pauses and back-and-forth (withdrawal)
  motion. How long the pauses and withdrawals last, and how much the camera rolls, are this
  module's choices (`PAUSE_FRACTION`, `WITHDRAWAL_FRACTION`, `ROLL`): cecum_t1_a, held by a
  robot, barely pauses or rolls; a hand-held clinical scope does both.
- Kept off the wall: `path._MIN_CLEARANCE_MM` (2.5 mm) from the wall along the whole path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Speed of a moving camera (outside pauses and the turn-arounds of a withdrawal), in units of
#: the mean speed: 0.1-0.7 mm a frame at the default mean of 0.2 mm.
SPEED_RANGE = (0.5, 3.5)
#: Frame-to-frame spread of the step length (sd of a multiplicative normal factor): cecum_t1_a's
#: median 11% departure from its 9-frame mean is 0.67 sd of 0.16.
JITTER = 0.16
#: Share of the frames spent in each pause (at most 0.02 mm a frame), and in the withdrawal.
PAUSE_FRACTION = (0.04, 0.08)
WITHDRAWAL_FRACTION = (0.06, 0.12)
#: Scale of the roll about the optical axis (1 = `make_path`'s default, tens of degrees):
#: 0.15 rolls the camera by a few to ~15 degrees over a sequence.
ROLL = 0.15
#: Scale of the lateral offset and the yaw/pitch wobble (1 = `make_path`'s default).
WOBBLE = 0.6
#: Sequences shorter than this have neither pauses nor a withdrawal (too short to show one).
MIN_FRAMES_FOR_EPISODES = 60


@dataclass(frozen=True)
class PathStyle:
    """How a camera moves along its path (see the module doc for where each figure comes from).

    Attributes:
        heading_deg: the turn of the optical axis wanted over the sequence, degrees: the path
            starts where the colon's centreline turns by about this much over the path's
            extent (None: at the start of the colon, as unstyled paths do).
        bend_deg: the bend built into the colon for such a turn (`make_scene(bend_deg=...)`),
            degrees; 0 = none.
        pauses: number of pauses (the camera stops for a while).
        withdrawal: whether the camera backs up once and comes forward again.
    """

    heading_deg: float | None = None
    bend_deg: float = 0.0
    pauses: int = 1
    withdrawal: bool = True

    @property
    def wobble(self) -> float:
        return WOBBLE

    @property
    def roll(self) -> float:
        return ROLL


def bend_for(heading_deg: float) -> float:
    """The colon bend that gives a path of ~50-80 mm about `heading_deg` of turn, degrees.

    The scene's curvature is capped (`scene.MAX_CURVATURE`, 1/80 mm: 0.7 degrees a mm), so a
    straight stretch turns by at most ~20-25 degrees over 60 mm; larger turns need a bend,
    which is longer than the path and only partly traversed, hence the factor.
    """
    return 0.0 if heading_deg < 15.0 else min(1.4 * heading_deg, 80.0)


def styled(heading_deg: float, pauses: int = 1, withdrawal: bool = True) -> PathStyle:
    """A C3VD-like style turning by about `heading_deg` over the sequence."""
    return PathStyle(heading_deg=float(heading_deg), bend_deg=bend_for(heading_deg), pauses=pauses,
                     withdrawal=withdrawal)


#: Turns of the first clips a writer plans (degrees): clip 0 like cecum_t1_a (6.5 measured),
#: clip 1 (C3VD's cecum_t4_b, a test sequence) curved, clip 2 in between; later ones are drawn.
FIRST_HEADINGS = (8.0, 50.0, 20.0)
HEADING_RANGE = (5.0, 60.0)


def clip_style(index: int, seed: int) -> PathStyle:
    """The style of clip `index` of a C3VD-like or EndoMapper-like dataset written with `seed`."""
    if index < len(FIRST_HEADINGS):
        return styled(FIRST_HEADINGS[index])
    rng = np.random.default_rng([int(seed), 0x4EAD, int(index)])
    return styled(rng.uniform(*HEADING_RANGE), pauses=int(rng.integers(1, 3)))


def signed_steps(rng: np.random.Generator, n_frames: int, mean_speed: float, style: PathStyle) -> np.ndarray:
    """Signed step lengths along the path between consecutive frames, mm.

    Args:
        rng: the path's generator.
        n_frames: frames of the sequence (>= 1).
        mean_speed: the mean of |step|, mm per frame (the travel is (n_frames - 1) * mean_speed).
        style: pauses and withdrawal to include.

    Returns:
        (n_frames - 1,) float64: > 0 forward, < 0 backward; sum(|steps|) = (n_frames - 1) * mean_speed
        and every |step| <= 3.5 mean_speed (moving ones >= 0.5 mean_speed, to ~1%).
    """
    n = n_frames - 1
    if n <= 0:
        return np.zeros(0)
    t = np.arange(n, dtype=np.float64)
    # A slowly varying speed (a few cycles per sequence) with the measured frame-to-frame jitter.
    wave = sum(rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * t / rng.uniform(60.0, 300.0) + rng.uniform(0, 2 * np.pi))
               for _ in range(3))
    v = mean_speed * np.exp(0.6 * wave / 1.5) * np.clip(1.0 + JITTER * rng.standard_normal(n), 0.5, 1.5)
    gate = np.ones(n)
    sign = np.ones(n)
    if n_frames >= MIN_FRAMES_FOR_EPISODES:
        spans = _episode_spans(rng, n, style)
        for kind, start, length in spans:
            x = (t[start:start + length] - start + 0.5) / length
            if kind == "pause":  # slow down, stand (nearly) still for 60% of the span, speed up
                gate[start:start + length] = np.minimum(gate[start:start + length], 1.0 - _reverse_gate(x))
            else:  # back up, slowing to a stop at each end (the camera turns around twice)
                sign[start:start + length] = -1.0
                gate[start:start + length] = np.minimum(gate[start:start + length], _reverse_gate(x))
    moving = v * gate
    lo, hi = (mean_speed * k for k in SPEED_RANGE)
    full = gate > 0.999
    for _ in range(6):  # rescale to the mean, then keep moving frames inside the measured range
        moving *= (n * mean_speed) / moving.sum()
        moving[full] = np.maximum(moving[full], lo)
        np.minimum(moving, hi, out=moving)
    moving *= (n * mean_speed) / moving.sum()  # the last rescale is tiny: steps stay within ~1% of the range
    return sign * moving


def _reverse_gate(x: np.ndarray) -> np.ndarray:
    """Speed factor over a withdrawal (x in (0, 1)): 0.005 at both ends, 1 over the middle 60%."""
    edge = np.minimum(np.minimum(x, 1.0 - x) / 0.2, 1.0)
    return 0.005 + 0.99 * np.sin(0.5 * np.pi * edge) ** 2


def _episode_spans(rng: np.random.Generator, n: int, style: PathStyle) -> list[tuple[str, int, int]]:
    """Non-overlapping (kind, first step, length) of the pauses and the withdrawal, in steps."""
    kinds = ["pause"] * style.pauses + (["withdrawal"] if style.withdrawal else [])
    lengths = []
    for kind in kinds:
        lo, hi = PAUSE_FRACTION if kind == "pause" else WITHDRAWAL_FRACTION
        lengths.append(max(4, int(round(rng.uniform(lo, hi) * n))))
    # Episodes sit in the middle 80% of the sequence, in a random order, with gaps between them.
    order = rng.permutation(len(kinds))
    free = int(0.8 * n) - sum(lengths)
    if free < len(kinds):
        return []
    cuts = np.sort(rng.integers(0, free, len(kinds)))
    spans, pos = [], int(0.1 * n)
    prev = 0
    for j, k in enumerate(order):
        pos += int(cuts[j] - prev)
        prev = int(cuts[j])
        spans.append((kinds[k], pos, lengths[k]))
        pos += lengths[k]
    return spans


def heading_start(turn_of_window: np.ndarray, starts: np.ndarray, heading_deg: float,
                  rng: np.random.Generator) -> float:
    """Where to start a path so that the centreline turns by about `heading_deg` over it.

    Args:
        turn_of_window: (k,) the centreline's turn, degrees, over the path's extent from each start.
        starts: (k,) the candidate starts, mm of arc length.
        heading_deg: the turn wanted, degrees.

    Returns:
        A start, mm: drawn among those within 3 degrees of the best match.
    """
    err = np.abs(turn_of_window - heading_deg)
    close = np.flatnonzero(err <= err.min() + 3.0)
    return float(starts[close[rng.integers(len(close))]])


__all__ = ["PathStyle", "clip_style", "signed_steps", "styled", "bend_for", "heading_start"]

