"""The fast renderer's first compile on two cores (datasets/synthetic/jit_warm.py): the helper
compiles exactly the signatures the renderer then calls (else the frame would compile them
again and the helper would be wasted work), starts only while the cache is cold, is always
reaped, and a warm-up that fails leaves the cache marked cold."""

from __future__ import annotations

import pytest

import prism.datasets.synthetic.fast as fast
from prism.datasets.synthetic import jit_warm


def test_the_helper_compiles_the_signatures_the_renderer_calls():
    jit_warm.compile_late()
    scene, camera, poses = jit_warm.warm_up_scene()
    fast.render_frame_fast(scene, camera, poses[0], seed=0, next_pose=poses[1])
    for kernel, _ in jit_warm.late_calls():
        # A second signature would be the frame's own, compiled because the helper's differed.
        assert len(kernel.signatures) == 1, (kernel.py_func.__name__, kernel.signatures)
    assert [kernel.py_func.__name__ for kernel, _ in jit_warm.late_calls()] == [name for _, name in jit_warm.LATE]


@pytest.fixture
def marker(tmp_path, monkeypatch):
    path = tmp_path / "cache" / "prism-fast-renderer-test.warm"
    monkeypatch.setattr(jit_warm, "_marker", lambda: path)
    return path


def test_a_helper_starts_while_the_cache_is_cold_and_is_reaped(marker):
    helper = jit_warm.start_helper()
    assert helper is not None and helper.poll() is None
    jit_warm.finish(helper)
    assert helper.returncode is not None  # stopped (or done) and waited for: no zombie
    assert marker.exists()
    assert jit_warm.start_helper() is None  # the cache is marked warm: no helper


def test_warm_up_marks_the_cache_warm_only_when_its_frame_rendered(marker, monkeypatch):
    started = []
    start = jit_warm.start_helper
    monkeypatch.setattr(jit_warm, "start_helper", lambda: started.append(start()) or started[-1])

    def broken(*args, **kwargs):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(fast, "render_frame_fast", broken)
    with pytest.raises(RuntimeError, match="interrupted"):
        fast.warm_up()
    assert not marker.exists()
    assert started[0] is not None and started[0].returncode is not None
    monkeypatch.undo()
    monkeypatch.setattr(jit_warm, "_marker", lambda: marker)
    assert fast.warm_up() > 0.0
    assert marker.exists()
