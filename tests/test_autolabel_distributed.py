"""Scale-out: ``torchrun --nproc-per-node 2 -m vsrd autolabel`` splits the targets of a sequence
between two CPU processes with no target lost or labeled twice."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from vsrd.autolabel.config import quick_preset
from vsrd.autolabel.run import plan_targets, target_record_path
from vsrd.data.kitti360 import read_kitti360


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory):
    from vsrd.data.synthetic import SynthConfig, generate_sequence

    root = tmp_path_factory.mktemp("distributed")
    config = SynthConfig(frames=16, parked_cars=4, moving_cars=1, half_resolution=True,
                         progress=False, workers=1, seed=3)
    generate_sequence(root, config)
    return root, config.sequence_name


def test_torchrun_splits_targets_without_loss_or_duplicates(tiny_sequence, tmp_path):
    root, name = tiny_sequence
    expected, _ = plan_targets(read_kitti360(root, name), quick_preset())
    assert len(expected) >= 3, "the tiny sequence must give each of two ranks work"
    out = tmp_path / "out"
    environment = dict(os.environ, OMP_NUM_THREADS="1")
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        environment.pop(key, None)
    completed = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
         "-m", "vsrd", "autolabel", "--root", str(root), "--sequence", name, "--out", str(out),
         "--no-progress", "quick", "--config.optim.steps", "2"],
        capture_output=True, text=True, timeout=600, env=environment,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    # Each rank reports its own shard: together they labeled every target exactly once.
    reports = re.findall(r"shard (\d)/2: (\d+) targets labeled", completed.stdout)
    assert sorted(rank for rank, _ in reports) == ["0", "1"]
    assert sum(int(count) for _, count in reports) == len(expected)
    assert all(int(count) > 0 for _, count in reports)
    written = sorted(path.name for path in (out / "targets" / name).glob("*.json"))
    assert written == sorted(
        target_record_path(out, name, t.target_frame).name for t in expected
    )
