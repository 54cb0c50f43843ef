"""The fast renderer's first compile on two cores at once (fast.warm_up).

On a machine's first use every kernel compiles (34 CPU-s on an idle 2-core AMD EPYC Zen 5 VM)
and numba compiles one function at a time in a process. So warm_up starts one helper process
that compiles four of the kernels the frame needs last (`LATE`: settle, shade_pixels,
fold_edges, occluded; ~13 CPU-s of the 34) from arguments of the types the renderer passes
(`late_calls`), while the warm-up frame compiles the others in the calling process and, by the
time it reaches the four, loads them from numba's cache (cache=True) instead of compiling
them again. A helper that has not finished when the frame has is stopped (the frame compiled
what it still lacked); one that fails changes nothing but the time.

Once the kernels are cached, a marker file beside numba's cache (`_marker`: the renderer's
source files' times and sizes, as numba's cache index keeps them, numba's version, the
processor and Python's version) says so, and no helper starts.
"""

from __future__ import annotations

import hashlib
import logging
import subprocess
import sys
from pathlib import Path

import numba as nb
import numpy as np

logger = logging.getLogger(__name__)

#: (module, kernel) the helper compiles, in the order the frame needs them.
LATE = (("jit_march", "settle"), ("jit_shade", "shade_pixels"), ("jit_image", "fold_edges"),
        ("jit_pixels", "occluded"))
HELPER_WAIT_S = 10.0  # for the helper to exit once told to stop (SIGTERM, then SIGKILL)


def warm_up_scene():
    """(scene, camera, poses) of the warm-up frame: a 32x24 pinhole in a 200 mm colon, two poses."""
    from prism.core.cameras import PinholeRadTan
    from prism.datasets.synthetic.path import make_path
    from prism.datasets.synthetic.scene import make_scene

    scene = make_scene(0, length_mm=200.0)
    path = make_path(scene, 2, 0.5, 0)
    camera = PinholeRadTan(32, 24, fx=16.0, fy=16.0, cx=15.5, cy=11.5)
    return scene, camera, path.poses


def late_calls() -> list[tuple[object, tuple]]:
    """(kernel, arguments) for each of `LATE`: the warm-up frame's tables, and arrays of the
    dtypes, dimensions and layouts render_frame_fast passes (their values do not matter: only
    their numba types are used, tests/datasets/test_synthetic_warm.py checks they match)."""
    from prism.datasets.synthetic import jit_image, jit_march, jit_pixels, jit_shade
    from prism.datasets.synthetic.fast_mesh import _lens
    from prism.datasets.synthetic.jit_scene import scene_tables
    from prism.datasets.synthetic.jit_texture import texture_tables

    scene, camera, poses = warm_up_scene()
    lens = _lens(camera, "circle")
    rays = lens.kernel_tables[-1]
    tabs, tex, march = scene_tables(scene), texture_tables(scene), jit_march.march_tables(scene)
    rot, origin = np.ascontiguousarray(poses[0][:3, :3]), np.ascontiguousarray(poses[0][:3, 3])
    m, n_pix = rays.shape[0], camera.width * camera.height
    shape = (camera.height, camera.width)
    f64, i64 = np.zeros(m), np.zeros(m, dtype=np.int64)
    grid = np.zeros(shape)
    return [
        (jit_march.settle, (tabs, march, origin, np.zeros((m, 3)), f64, f64, np.zeros(m, dtype=np.bool_), 1.0, f64,
                            f64, f64, np.zeros((m, 6)), np.zeros(m, dtype=np.bool_))),
        (jit_shade.shade_pixels, (tabs, tex, rot, rays, lens.pix, np.zeros(m, dtype=np.int8), f64, f64,
                                  np.zeros((m, 6)), np.zeros(6), np.zeros((3, n_pix), dtype=np.float32),
                                  np.zeros((4, n_pix)), np.zeros((2, n_pix, 3), dtype=np.float32),
                                  np.zeros((n_pix, 3)), np.zeros(n_pix, dtype=np.int64))),
        (jit_image.fold_edges, (grid, np.zeros(shape, dtype=np.bool_), lens.ok, lens.rays,
                                np.zeros(shape, dtype=np.int64), grid, grid, grid, np.zeros(shape, dtype=np.uint8))),
        (jit_pixels.occluded, (tabs, march, f64, 1, 1, np.zeros(3, dtype=np.int64), origin, origin, rot, rays, f64,
                               f64, i64, np.zeros((3, m)), np.zeros(m, dtype=np.bool_))),
    ]


def compile_late() -> None:
    """Compile (or load from the cache) the kernels of `LATE` for their `late_calls` types."""
    for kernel, args in late_calls():
        kernel.compile(tuple(nb.typeof(a) for a in args))


def _marker() -> Path:
    """The file that says this machine's cache holds the kernels of these sources."""
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for source in sorted(here.glob("*.py")):
        stat = source.stat()  # numba's own cache index is stamped with each source's mtime and size
        digest.update(f"{source.name} {stat.st_mtime_ns} {stat.st_size}".encode())
    from llvmlite import binding

    digest.update(f"{nb.__version__} {binding.get_host_cpu_name()} {sys.version_info[:2]}".encode())
    cache = Path(nb.config.CACHE_DIR) if nb.config.CACHE_DIR else here / "__pycache__"
    return cache / f"prism-fast-renderer-{digest.hexdigest()[:16]}.warm"


def start_helper():
    """The helper process compiling `LATE` (a subprocess.Popen), or None where the marker says
    the cache is warm or the helper cannot start."""
    try:
        if _marker().exists():
            return None
        code = ("from prism.core.worker_pool import die_with_parent; die_with_parent(); "
                "from prism.datasets.synthetic.jit_warm import compile_late; compile_late()")
        return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:
        logger.debug("no compile helper", exc_info=True)
        return None


def stop(helper) -> None:
    """Stop the helper if it is still at work, and reap it (None: nothing to do)."""
    if helper is None:
        return
    if helper.poll() is None:
        helper.terminate()
    try:
        helper.wait(timeout=HELPER_WAIT_S)
    except subprocess.TimeoutExpired:
        helper.kill()
        helper.wait()


def finish(helper) -> None:
    """After a warm-up frame that rendered: stop the helper if it is still at work (the frame
    compiled all it needed), and write the marker (best effort: an unwritable cache only costs
    a helper next time)."""
    stop(helper)
    try:
        marker = _marker()
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        logger.debug("could not write the warm marker", exc_info=True)
