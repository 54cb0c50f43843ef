"""The trajectories of several `prism-eval run` folders on one clip, in one picture.

`prism-demo` and `bench/learning.py` evaluate the untrained networks, stage 2 and stage 3 on
the same test set; this puts their estimates of one clip, each Sim(3)-aligned to the ground
truth as the ATE is (evo's `--align --correct_scale`), on one set of axes:

    clip = most_curved_clip([untrained_dir, stage2_dir, stage3_dir][0])
    write_stage_picture([("untrained", d0), ("stage 2", d2), ("stage 2 + 3", d3)], clip, out_png)

It reads only what `prism-eval run` writes: `trajectories/<clip>_est.tum` and `_gt.tum`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from prism.datasets.synthetic.path_stats import trajectory_stats
from prism.core.errors import InputError
from prism.core.image_io import rgb_to_bgr, write_image
from prism.pipeline import plotting  # at import: eval_report (safe_name, below) loads it anyway
from prism.train import trajectory_io
from prism.train import trajectory_metrics as metrics
from prism.train.eval_report import safe_name


def _tum(run: Path, clip: str, kind: str) -> trajectory_io.Trajectory:
    path = Path(run) / "trajectories" / f"{safe_name(clip)}_{kind}.tum"
    if not path.is_file():
        raise InputError(path, f"missing; expected the {kind} trajectory `prism-eval run --out {run}` writes")
    return trajectory_io.read_tum(path)


def clips_with_ground_truth(run: Path) -> list[str]:
    """The clips (file names, as `safe_name` writes them) of a run folder with a ground-truth trajectory."""
    return sorted(p.name[: -len("_gt.tum")] for p in (Path(run) / "trajectories").glob("*_gt.tum"))


def most_curved_clip(run: Path) -> str:
    """The clip of `run` whose ground truth turns most (first to last optical axis, degrees)."""
    clips = clips_with_ground_truth(run)
    if not clips:
        raise InputError(Path(run) / "trajectories", "holds no *_gt.tum; expected a prism-eval run of a test set "
                                                     "with poses")
    ground_truths = ((c, _tum(run, c, "gt").poses) for c in clips)  # each file read once
    turns = [(trajectory_stats(poses).heading_deg, c) for c, poses in ground_truths if len(poses) >= 2]
    return max(turns)[1]


def aligned_series(runs: Sequence[tuple[str, Path]], clip: str) -> tuple[np.ndarray, list[tuple[str, np.ndarray]]]:
    """Ground-truth centres (N, 3) mm and each run's Sim(3)-aligned estimate (label with its scale, (N, 3))."""
    gt = None
    series = []
    for label, run in runs:
        ref, est = _tum(run, clip, "gt").poses, _tum(run, clip, "est").poses
        if gt is None:
            gt = ref
        elif ref.shape != gt.shape or not np.allclose(ref, gt, atol=1e-6):
            raise InputError(run, f"its ground truth of {clip} differs from {runs[0][1]}'s: not the same test set")
        aligned, sim = metrics.align_trajectory(ref, est, "sim3")
        series.append((f"{label} (scale {sim.scale:.3g})", aligned[:, :3, 3]))
    return gt[:, :3, 3], series


def write_stage_picture(runs: Sequence[tuple[str, Path]], clip: str, out: Path, fps: float | None = None) -> Path:
    """The estimates of `clip` by each (label, run folder), aligned, against the ground truth, as a PNG."""
    gt, series = aligned_series(runs, clip)
    heading = trajectory_stats(_tum(runs[0][1], clip, "gt").poses).heading_deg
    title = f"{clip}: {len(gt)} frames, turns {heading:.0f} deg; estimates Sim(3)-aligned"
    image = plotting.trajectory_image(series, gt, title=title, unit="mm", fps=fps)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_image(out, rgb_to_bgr(image))
    return out
