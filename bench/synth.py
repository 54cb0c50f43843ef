"""Frames per second of the synthetic writers: render only, and render + write, per layout.

    python bench/synth.py [--size 320x256] [--frames 30] [--clips 1] [--seed 0] [--out DIR]
                          [--workers N] [--compare 8] [--compare-size 360x288] [--layouts ...]

First, the two renderers side by side (`--compare N` frames, 0 to skip): CPU-seconds per frame
of the reference (render.py) and of the fast renderer (fast.py) on the same C3VD-like clip
(C3VD's camera at `--compare-size`, octagon field, 0.5 mm a frame, occlusion on), frame by
frame in turn so that both see the same load, and their ratio. The fast renderer's compiled
kernels (numba: compiled on a machine's first use, then loaded from its cache) and its
per-camera tables (built once per camera and field) are timed apart; one warm-up frame of each
is not counted. Then their agreement on clean renders (noise and vignetting off) of two frames
of that clip, with the previous pose as the occlusion's next one: PSNR, valid pixels that
differ, depth differences where both see the wall, fold-edge pixels and how far each is from
the other renderer's nearest, occluded pixels. `--layouts` with no names skips the per-layout
table.

The baseline renders the same clips without writing anything, so the ratio of the two rates
is what putting frames on disk (PNG/TIFF, video encoding, polyline tracing) costs. The
write-only column replays the frames of the baseline from memory into the writer, timing the
writer alone. The last two columns write the same clips rendered by `--workers` processes
(default: one per core; pool start-up included) and their speed-up over one process. Output goes to a temporary folder unless --out is given; it is deleted afterwards.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from prism.datasets.synthetic import frame_seed, make_path, make_scene, render_frame, required_length_mm
import numpy as np
from scipy import ndimage

from prism.datasets.synthetic import RenderOptions
from prism.datasets.synthetic.fast import _lens, render_frame_fast, warm_up
from prism.datasets.synthetic.writers import LAYOUTS, parse_size, plan_clips, render_clip, write_dataset
from prism.datasets.synthetic.writers.c3vd import camera as c3vd_camera


def compare_renderers(frames: int, size: tuple[int, int], seed: int) -> dict:
    """CPU-seconds per frame of both renderers on one C3VD-like clip (see module doc).

    Returns {"reference": s, "fast": s, "ratio": reference / fast, "tables": s, "frames": n}.
    """
    cam = c3vd_camera(size)
    scene = make_scene(seed, length_mm=max(600.0, required_length_mm(frames + 2, 0.5)))
    path = make_path(scene, frames + 2, 0.5, seed)
    kernels = warm_up()
    start = time.process_time()
    _lens(cam, "octagon")
    tables = time.process_time() - start
    spent = {"reference": 0.0, "fast": 0.0}
    for i in range(frames + 1):
        for name, render in (("reference", render_frame), ("fast", render_frame_fast)):
            start = time.process_time()
            render(scene, cam, path.poses[i], seed=frame_seed(seed, i), field="octagon", next_pose=path.poses[i + 1])
            if i:  # frame 0 warms both up
                spent[name] += time.process_time() - start
    ref, fast = spent["reference"] / frames, spent["fast"] / frames
    agree = [agreement(scene, cam, path, i) for i in (1, frames)]
    return {"reference": ref, "fast": fast, "ratio": ref / fast, "tables": tables, "kernels": kernels,
            "frames": frames, "agreement": agree}


def agreement(scene, cam, path, i: int) -> dict:
    """How clean renders of frame i by both renderers agree (see module doc)."""
    args = dict(seed=1, field="octagon", options=RenderOptions.clean(), next_pose=path.poses[i - 1])
    ref = render_frame(scene, cam, path.poses[i], **args)
    fast = render_frame_fast(scene, cam, path.poses[i], **args)
    mse = np.mean((ref.rgb.astype(np.float64) - fast.rgb) ** 2)
    both = (ref.valid > 0) & (fast.valid > 0)
    diff = np.abs(ref.depth.astype(np.float64) - fast.depth)[both]
    # Distance of each fold-edge pixel to the other renderer's nearest one, pixels.
    far = [ndimage.distance_transform_edt(b.fold_edges == 0)[a.fold_edges > 0].max(initial=0.0)
           for a, b in ((ref, fast), (fast, ref))]
    return {"frame": i, "psnr": float(10 * np.log10(255.0**2 / mse)), "valid_diff": int((ref.valid != fast.valid).sum()),
            "valid": int(ref.valid.sum()), "depth_median": float(np.median(diff)), "depth_over_0_1": int((diff > 0.1).sum()),
            "edges": (int(ref.fold_edges.sum()), int(fast.fold_edges.sum())), "edge_far_px": max(far),
            "occluded": (int((ref.occlusion > 0).sum()), int((fast.occlusion > 0).sum()),
                         int(((ref.occlusion > 0) & (fast.occlusion == 0)).sum()))}


def _render_only(layout: str, clips: int, frames: int, size: tuple[int, int], seed: int):
    """Seconds to render the clips, and their frames (kept for the write-only run)."""
    kept = {}
    start = time.perf_counter()
    for clip in plan_clips(layout, clips, frames, size, None, seed):
        kept[clip.request.index] = list(render_clip(clip.request))
    return time.perf_counter() - start, kept


def _write(layout: str, out: Path, clips: int, frames: int, size: tuple[int, int], seed: int, source=None,
           workers: int = 1) -> float:
    start = time.perf_counter()
    write_dataset(layout, out, clips, frames, size, None, seed, source=source, workers=workers)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="320x256", help="frame size WxH (default 320x256)")
    parser.add_argument("--frames", type=int, default=30, help="frames per clip (default 30)")
    parser.add_argument("--clips", type=int, default=1, help="clips per layout (default 1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="keep the written layouts here")
    parser.add_argument("--layouts", nargs="*", default=list(LAYOUTS), choices=LAYOUTS)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="processes for the pooled run (default: one per core)")
    parser.add_argument("--compare", type=int, default=8,
                        help="frames for the reference-vs-fast renderer comparison (default 8; 0 skips it)")
    parser.add_argument("--compare-size", default="360x288", help="frame size of that comparison (default 360x288)")
    args = parser.parse_args()
    size = parse_size(args.size)
    if args.compare > 0:
        w, h = parse_size(args.compare_size)
        res = compare_renderers(args.compare, (w, h), args.seed)
        print(f"renderers at {w}x{h} (C3VD camera, octagon field, 0.5 mm/frame, occlusion), CPU s/frame over "
              f"{res['frames']} frames after one warm-up:")
        print(f"  reference {res['reference']:.3f}   fast {res['fast']:.3f}   ratio {res['ratio']:.1f}"
              f"   (fast, once: kernels {res['kernels']:.2f} s, per-camera tables {res['tables']:.3f} s)")
        print("  clean renders, fast against reference:")
        for a in res["agreement"]:
            print(f"    frame {a['frame']}: PSNR {a['psnr']:.1f} dB, valid differs at {a['valid_diff']} of {a['valid']} px, "
                  f"depth median {a['depth_median']:.1e} mm and {a['depth_over_0_1']} px > 0.1 mm, fold edges "
                  f"{a['edges'][0]}/{a['edges'][1]} px (farthest {a['edge_far_px']:.1f} px from the other's), "
                  f"occluded {a['occluded'][0]}/{a['occluded'][1]} px ({a['occluded'][2]} of the reference's missed)")
    if not args.layouts:
        return
    out = args.out or Path(tempfile.mkdtemp(prefix="prism-bench-synth-"))
    n = args.clips * args.frames
    print(f"{args.clips} clip(s) x {args.frames} frames at {size[0]}x{size[1]}, seed {args.seed}")
    print(f"{'layout':<12} {'render fps':>11} {'render+write fps':>17} {'ratio':>7} {'write-only fps':>15} "
          f"{f'{args.workers} workers fps':>16} {'speed-up':>9}")
    try:
        for layout in args.layouts:
            render_s, kept = _render_only(layout, args.clips, args.frames, size, args.seed)
            total_s = _write(layout, out / layout, args.clips, args.frames, size, args.seed)
            write_s = _write(layout, out / f"{layout}-replay", args.clips, args.frames, size, args.seed,
                             source=lambda request: iter(kept[request.index]))
            pooled_s = _write(layout, out / f"{layout}-pooled", args.clips, args.frames, size, args.seed,
                              workers=args.workers)
            print(f"{layout:<12} {n / render_s:>11.2f} {n / total_s:>17.2f} {total_s / render_s:>7.2f} "
                  f"{n / write_s:>15.1f} {n / pooled_s:>16.2f} {total_s / pooled_s:>9.2f}")
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
