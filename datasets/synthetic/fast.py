"""The fast renderer of the procedural colon: the same image formation and ground truth as
`render.render_frame` (the reference, kept for tests and benchmarks), found by rasterising the
wall's parametric form and refining every pixel on the exact surface in compiled loops
(numba kernels: jit_scene.py, jit_mesh.py, jit_image.py, jit_pixels.py, jit_shade.py,
jit_texture.py, jit_march.py, jit_noise.py).

The wall is a parametric surface: the point of tube coordinates (s, phi) is

    P(s, phi) = c(s) + r(s, phi) (cos phi N(s) + sin phi B(s))           (scene.py, mm)

so instead of marching every ray from the camera (render.py / trace.py), a frame is made in
four steps:

1. Dice (fast_mesh._plan, fast_mesh._mesh; jit_mesh.py). A probe of the wall (1 mm x 64 angles)
   says how fast the direction to the wall turns with s and phi and what the lens can see;
   rows of constant s and columns of phi are spaced so that a mesh step turns the view by at
   most a few pixels and a fold's chord stays within a quarter pixel of it. The far end is
   closed by a cap.
2. Rasterise (jit_image.project_points, jit_image.raster). Vertices go through the camera
   model by a lookup table over the stereographic chart of directions (fast_mesh._Lens, built
   once per camera and field); triangles whose vertices all face away from the camera are
   dropped, and the nearest triangle wins each pixel centre.
3. Refine and shade (jit_pixels.trace_pixels, jit_shade.shade_pixels). From the winner's
   interpolated distance and arc length, Newton's method along the pixel's own ray on the
   scene's f (the function the reference tracer finds the zeros of), with the exact gradient
   at each iterate, until the depth is within 1e-3 mm (1.13-1.16 evaluations of f a pixel
   on average, measured on three 360x288 frames with the 8-pixel mesh step); then the exact normal, render._light's
   lighting and texture, the z-depth and the fold coordinates. Rays that
   graze the wall near the seed, pixels without a triangle and near caps (a few a frame) get
   the reference's method ray by ray (jit_march.settle: a window of samples around the seed,
   else trace.py's march by free balls, and its regula falsi).
4. Ground truth and image (jit_pixels.occluded, jit_image.fold_edges, jit_image.encode).
   Occlusion: the mesh is rasterised again from the next camera centre, in the window of
   that view where the frame's hits fall (jit_pixels.occlusion_targets); where it shows a wall
   nearer than a point (or an outline next to it), f is sampled along the segment from that
   centre to the point, and a sample beyond the wall hides it (the reference's margin: the
   segment stops max(0.3 mm, 1%) short of the point). Fold edges by edges.py's rule, and
   render._encode's vignetting, gamma and sensor noise (its Gaussian read and shot noise, the
   normal draws from a ziggurat on SplitMix64 seeded with the frame's seed, jit_noise.py: the
   same distribution as the reference's `np.random.default_rng(seed)`, not the same bits).

Deterministic: the same arguments give byte-identical arrays; a frame rendered alone equals
the same frame of a sequence. How it compares with the reference (tests/datasets/
test_synthetic_fast.py; bench/RESULTS.md "synth renderers"): the agreement tests' bounds
(clean PSNR >= 35 dB, depth within 0.1 mm off contours, fold edges within a pixel) with
margin; both differ on a few contour pixels where a ray grazes a fold's crest, and the fast
occlusion also marks points whose segment dips < 0.1 mm into a crest, which the reference's
march steps past.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from prism.datasets.synthetic.fast_mesh import _in_frame, _lens, _mesh, _plan
from prism.datasets.synthetic.jit_image import encode, fold_edges, gamma_table, project_points, raster
from prism.datasets.synthetic.jit_march import march_tables, settle
from prism.datasets.synthetic.jit_mesh import camera_tube
from prism.datasets.synthetic.jit_noise import standard_normals
from prism.datasets.synthetic.jit_pixels import occluded, occlusion_targets, trace_pixels
from prism.datasets.synthetic.jit_scene import scene_tables
from prism.datasets.synthetic.jit_shade import shade_pixels
from prism.datasets.synthetic.jit_texture import texture_tables
from prism.datasets.synthetic.path import CameraPath
from prism.datasets.synthetic.render import RenderedFrame, RenderOptions, _check_pose, sequence_of
from prism.datasets.synthetic.scene import ColonScene
from prism.datasets.synthetic.trace import check_inside

logger = logging.getLogger(__name__)

OCC_ZOOM = 1.0  # resolution of the occlusion raster, relative to the image (0.5 misses occluded points)



def _camera(scene: ColonScene, origin: np.ndarray) -> tuple[float, float]:
    """(s, f) of the camera centre (3,), mm: its arc length (from the nearest centreline node
    on scene._coarse_s's 4 mm grid) and the wall function there (jit_mesh.camera_tube)."""
    return camera_tube(scene_tables(scene), origin, max(1, int(round(4.0 / scene.ds_mm))))


_SCRATCH = threading.local()


def _scratch(name: str, shape: tuple, dtype=np.float64, fill=None) -> np.ndarray:
    """A C-contiguous array of `shape` kept between frames (per thread; filled with `fill`,
    else its contents are undefined), for the arrays a frame uses and drops. Fresh arrays of
    this size are new pages each frame, and the kernel first writing them pays the page
    faults: 46-56 ms a 360x288 frame against 42 with glibc told to keep freed memory (measured
    on the 2-core VM). What a frame returns is never one of these."""
    held = _SCRATCH.__dict__.get(name)
    size = math.prod(shape)
    if held is None or held.dtype != dtype or held.size < size:
        held = np.empty(size, dtype=dtype)
        _SCRATCH.__dict__[name] = held
    out = held[:size].reshape(shape)
    if fill is not None:
        out.fill(fill)
    return out


def _draw(lut, verts, grads, tris, use_tri, centre, rot, width, height, shift=(0.0, 0.0), zoom=1.0,
          depth_only=False, window=(0, 0)):
    """Rasterise the triangles `use_tri` of the mesh seen from `centre` that have a vertex
    facing it (grads . (vertex - centre) < 0) on a (height, width) grid of the image's pixels
    x zoom + shift: (zbuf, win, bary) (win and bary empty when `depth_only`), scratch arrays
    (`_scratch`) valid until the next frame's. `depth_only`: the grid may be a window of a
    larger one, at column and row `window` of it."""
    uv = _scratch("uv", (len(verts), 2))
    dist = _scratch("dist", (len(verts),))
    front = _scratch("front", (len(verts),), np.bool_)
    project_points(*lut, verts, grads, centre, rot, np.asarray(shift, dtype=np.float64), float(zoom), uv, dist, front)
    pass_ = "occlusion" if depth_only else "frame"
    zbuf = _scratch("zbuf " + pass_, (width * height,), fill=np.inf)
    n = 0 if depth_only else width * height
    win = _scratch("win", (n,), np.int64, fill=-1)
    bary = _scratch("bary", (n, 2))  # read only where win has a triangle, which raster writes
    raster(uv, dist, front, tris, use_tri, width, height, zbuf, win, bary, (int(window[0]), int(window[1])))
    return zbuf, win, bary


def render_frame_fast(scene: ColonScene, camera, pose_c2w, *, seed: int, field: str = "circle",
                      options: RenderOptions = RenderOptions(), next_pose=None) -> RenderedFrame:
    """`render.render_frame` by rasterisation and per-pixel refinement (see module doc).

    Same arguments and the same RenderedFrame (shapes, dtypes, units, conventions) as the
    reference; the values agree with it to within the tests' tolerances
    (tests/datasets/test_synthetic_fast.py), not bit for bit.
    """
    pose = _check_pose(pose_c2w)
    nxt = None if next_pose is None else _check_pose(next_pose)
    lens = _lens(camera, field)
    *lut, rays = lens.kernel_tables
    tabs, tex = scene_tables(scene), texture_tables(scene)
    width, height = lens.width, lens.height
    rot, origin = np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3])
    s_cam, f_cam = _camera(scene, origin)
    check_inside(scene, origin, s_cam, f_cam)

    also = nxt[:3, 3] if nxt is not None and options.occlusion else None
    verts, grads, svals, tris, is_cap = _mesh(scene, *_plan(scene, lens, origin, rot, s_cam, also))
    # A cap's centre has no gradient: count it as facing the camera so the cap is drawn.
    grads_front = grads.copy()
    cap_centres = np.unique(tris[is_cap, 0])
    grads_front[cap_centres] = origin - verts[cap_centres]
    zbuf, win, bary = _draw(lut, verts, grads_front, tris, np.ones(len(tris), dtype=bool), origin, rot,
                            width, height)

    ok = lens.ok
    pix = lens.pix
    n_pix = width * height
    out32 = np.zeros((3, n_pix), dtype=np.float32)  # z-depth, shading, specular
    # Scratch read only where a pixel is valid (fold_edges) or a ray has a seed (settle), so
    # left unfilled: they are written there first.
    out64 = _scratch("out64", (4, n_pix))  # t, fold x, fold height, fold lift
    vec32 = np.zeros((2, n_pix, 3), dtype=np.float32)  # albedo, camera-frame normal
    linear = _scratch("linear", (n_pix, 3), fill=0.0)
    fold_id = _scratch("fold_id", (n_pix,), np.int64)
    images = (out32, out64, vec32, linear, fold_id)
    light = np.array([options.light_mm, *options.light_rgb, options.specular, options.shininess], dtype=np.float64)
    t_hit, s_hit = _scratch("t_hit", (pix.size,)), _scratch("s_hit", (pix.size,))
    state = _scratch("state", (pix.size, 6))
    status = _scratch("status", (pix.size,), np.int8)  # trace_pixels writes every ray's
    trace_pixels(tabs, origin, rot, rays, pix, zbuf, win, bary, tris, svals, is_cap, float(options.max_depth_mm),
                 t_hit, s_hit, state, status)
    # Rays Newton's method could not settle (they graze the wall near the seed), pixels with
    # no triangle and caps nearer than the depth cap: the reference's method, ray by ray.
    # (Called even with no such ray, so that a first frame compiles every kernel: see warm_up.)
    redo = np.nonzero(status >= 2)[0]
    rz = np.ascontiguousarray(rays[redo, 2])
    t_r, s_r, state_r = np.zeros(redo.size), np.zeros(redo.size), np.zeros((redo.size, 6))
    hit_r = np.zeros(redo.size, dtype=np.bool_)
    settle(tabs, march_tables(scene), origin, np.ascontiguousarray(_in_frame(rays[redo], rot.T)), t_hit[redo],
           s_hit[redo], status[redo] == 2, s_cam, options.max_depth_mm / rz, t_r, s_r, state_r, hit_r)
    if redo.size:
        logger.debug("fast render: %d rays settled ray by ray (%d without a seed), %d hits", redo.size,
                     int((status[redo] == 4).sum()), int(hit_r.sum()))
    status[redo] = np.where(hit_r, 1, 0)
    t_hit[redo], s_hit[redo], state[redo] = t_r, s_r, state_r
    shade_pixels(tabs, tex, rot, rays, pix, status, t_hit, s_hit, state, light, *images)
    hp = np.nonzero(status == 1)[0]

    shape = (height, width)
    valid = np.zeros(n_pix, dtype=np.uint8)
    valid[pix[hp]] = 1
    valid = valid.reshape(shape)
    edges = np.zeros(shape, dtype=np.uint8)
    fold_edges(out64[0].reshape(shape), valid.astype(bool), ok, lens.rays, fold_id.reshape(shape),
               out64[1].reshape(shape), out64[2].reshape(shape), out64[3].reshape(shape), edges)
    occlusion = np.zeros(n_pix, dtype=np.uint8)
    if also is not None and hp.size:
        # The occlusion raster: the current orientation and lens from the next centre, on a grid
        # a quarter image wider on each side (walls beside the camera occlude from behind it),
        # drawn only in the window where the hits fall (the same distances there, to rounding:
        # the same verdicts on every tested frame; on the benchmark's 360x288 frames the window
        # is 47% of the grid and the raster 1.2 -> 1.0 ms).
        zoom = OCC_ZOOM
        gw0, gh0 = int(np.ceil(width * zoom)), int(np.ceil(height * zoom))
        mx, my = gw0 // 4, gh0 // 4
        gw, gh = gw0 + 2 * mx, gh0 + 2 * my
        centre = np.ascontiguousarray(also)
        work = _scratch("occluded work", (3, rays.shape[0]))
        wx, wy, ww, wh = occlusion_targets(*lut, gw, gh, np.array([mx, my], dtype=np.float64), zoom, centre,
                                           origin, rot, rays, t_hit, hp, work)
        hidden = np.zeros(hp.size, dtype=np.bool_)
        if ww:
            zb2, _, _ = _draw(lut, verts, grads, tris, ~is_cap, centre, rot, ww, wh, shift=(mx, my), zoom=zoom,
                              depth_only=True, window=(wx, wy))
            occluded(tabs, march_tables(scene), zb2, gw, gh, np.array([wx, wy, ww], dtype=np.int64), centre, origin,
                     rot, rays, t_hit, s_hit, hp, work, hidden)
        occlusion[pix[hp[hidden]]] = 255
    rgb = np.zeros((height, width, 3), dtype=np.uint8)
    noise = np.zeros((0, 0, 0))
    if options.noise:  # standard normals from the seed (jit_noise: not default_rng's bits, 6x faster)
        noise = _scratch("noise", (height, width, 3))
        standard_normals(np.uint64(seed), noise)
    encode(linear.reshape(height, width, 3), ok, float(options.vignetting), float(options.exposure),
           gamma_table(options.gamma), noise, float(options.read_noise),
           float(options.shot_noise), rgb)
    return RenderedFrame(
        rgb=rgb, depth=out32[0].reshape(shape), pose=pose.copy(), valid=valid, occlusion=occlusion.reshape(shape),
        fold_edges=edges, shading=out32[1].reshape(shape), albedo=vec32[0].reshape(height, width, 3),
        specular=out32[2].reshape(shape), normals=vec32[1].reshape(height, width, 3), field=ok.astype(np.uint8),
    )


def warm_up() -> float:
    """Compile every kernel of the fast renderer, or load them from numba's cache (cache=True:
    the compiled code is kept in the package's __pycache__), by rendering one small frame with
    occlusion. The first use on a machine compiles for 34 CPU-seconds on an idle 2-core AMD
    EPYC Zen 5 VM (103 on a Zen 1 VM before the march's kernels stopped compiling once per
    literal iteration count), on two cores at once (jit_warm: a helper process compiles the
    kernels the frame needs last); afterwards a process loads them in ~0.3 s (1.6 s on the
    Zen 1). Call it before starting worker processes, so that they find the cache filled
    instead of each compiling the same code. Returns the CPU seconds it took (this process's
    and the helper's)."""
    from prism.datasets.synthetic import jit_warm

    def cpu() -> float:
        try:
            import resource  # POSIX: this process's CPU and its reaped children's (the helper)
        except ImportError:
            return time.process_time()
        own, helpers = (resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
        return own.ru_utime + own.ru_stime + helpers.ru_utime + helpers.ru_stime

    start = cpu()
    helper = jit_warm.start_helper()
    try:
        scene, camera, poses = jit_warm.warm_up_scene()
        render_frame_fast(scene, camera, poses[0], seed=0, next_pose=poses[1])
    except BaseException:
        jit_warm.stop(helper)
        raise
    jit_warm.finish(helper)
    return cpu() - start


def render_sequence_fast(scene: ColonScene, camera, path: CameraPath, *, seed: int, field: str = "circle",
                         options: RenderOptions = RenderOptions()):
    """`render.render_sequence` with `render_frame_fast` (frame i seeded with frame_seed(seed, i))."""
    yield from sequence_of(render_frame_fast, scene, camera, path, seed=seed, field=field, options=options)
