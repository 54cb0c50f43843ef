"""torchrun with two CPU processes (gloo) trains one model: the DDP path of prism-train."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from tests.train.fixtures import make_manifest, make_store


def _free_port() -> int:
    """A TCP port nothing listens on now: a fixed one collides with another run of the tests
    (two checkouts, or pytest-xdist workers) on the same machine."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.skipif(shutil.which("torchrun") is None, reason="torchrun is not on PATH")
def test_two_processes_split_the_epoch_and_only_rank_0_writes(tmp_path: Path):
    store = make_store(tmp_path / "s.zarr", n_clips=2, n_frames=6, size=64)  # 8 triplets
    make_manifest(store, tmp_path / "m.json")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        ["torchrun", "--nproc_per_node", "2", "--master_port", str(_free_port()), "-m", "prism.cli.train",
         "--manifest", str(tmp_path / "m.json"), "--preset", "baseline", "--device", "cpu", "--workers", "0",
         "--batch-size", "2", "--epochs", "1", "--log-every", "1", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=240,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    # 8 samples over 2 ranks of batch 2: 2 steps each; one summary (rank 0 only).
    assert result.stdout.count("stage 2: 2 steps") == 1
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if r["kind"] == "train"] == [1, 2]
    assert (tmp_path / "run" / "stage2.pt").is_file()
