"""Threads per process: explicit request, OMP_NUM_THREADS, cores / local processes."""

from __future__ import annotations

import os

import pytest
import torch

from vsrd.threads import available_cores, configure_threads, default_threads


def test_cores_are_shared_among_local_processes():
    assert default_threads({}, cores=16) == 16
    assert default_threads({"LOCAL_WORLD_SIZE": "2"}, cores=16) == 8
    assert default_threads({"LOCAL_WORLD_SIZE": "3"}, cores=16) == 5  # floor, not round
    assert default_threads({"LOCAL_WORLD_SIZE": "8"}, cores=2) == 1  # never 0


def test_omp_num_threads_is_respected():
    environ = {"OMP_NUM_THREADS": "3", "LOCAL_WORLD_SIZE": "2"}
    assert default_threads(environ, cores=16) == 3


@pytest.mark.parametrize("value", ["", "0", "-2", "two"])
def test_unusable_environment_values_fall_back_to_the_cores(value):
    assert default_threads({"OMP_NUM_THREADS": value, "LOCAL_WORLD_SIZE": value}, cores=4) == 4


def test_the_labeling_cap_bounds_the_default_but_not_an_explicit_request():
    from vsrd.threads import LABELING_THREAD_CAP

    assert default_threads({}, cores=16, cap=LABELING_THREAD_CAP) == 1
    assert default_threads({}, cores=16, cap=4) == 4
    assert default_threads({"LOCAL_WORLD_SIZE": "8"}, cores=16, cap=4) == 2
    assert default_threads({"OMP_NUM_THREADS": "3"}, cores=16, cap=1) == 3  # the user's variable wins
    before = torch.get_num_threads()
    try:
        assert configure_threads(2, {}, cap=1) == 2  # --threads wins
        assert configure_threads(None, {}, cap=1) == 1
    finally:
        torch.set_num_threads(before)


def test_available_cores_is_the_affinity_set():
    if hasattr(os, "sched_getaffinity"):
        assert available_cores() == len(os.sched_getaffinity(0))
    assert available_cores() >= 1


def test_configure_sets_torch_threads_and_restores():
    before = torch.get_num_threads()
    try:
        assert configure_threads(1) == 1
        assert torch.get_num_threads() == 1
        expected = default_threads({"LOCAL_WORLD_SIZE": "1"}, cores=available_cores())
        assert configure_threads(None, {"LOCAL_WORLD_SIZE": "1"}) == expected
        assert torch.get_num_threads() == expected
    finally:
        torch.set_num_threads(before)


def test_configure_rejects_a_non_positive_request():
    with pytest.raises(ValueError, match="--threads"):
        configure_threads(0)


def test_autolabel_command_has_the_threads_option():
    from vsrd.commands.autolabel import Autolabel
    from vsrd.commands.train import Train

    assert Autolabel.__dataclass_fields__["threads"].default is None
    assert Train.__dataclass_fields__["threads"].default is None
