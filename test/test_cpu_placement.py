"""Where the bring-up puts the lock-step pair (issue 10: pinned starts that were not ready
within 60 s while unpinned ones were; every graph took CPU 0): the first CPU unless another is
clearly less loaded by pinned threads, and the sampler behind that choice sees a busy loop
pinned to a CPU."""

from __future__ import annotations

import multiprocessing
import os

import pytest

from primitive_wbc.bringup import CPU_MARGIN, _single_cpu, choose_loop_cpu, pinned_load


@pytest.mark.parametrize(
    ("busy", "expected"),
    [
        ({0: 0.1, 1: 0.2, 2: 0.0}, 0),  # nothing clearly idler than the first
        ({0: 1.0, 1: 0.2, 2: 0.1}, 2),  # the first taken (other graphs' loops): the idlest
        ({0: 1.0, 1: 0.3, 2: 0.3}, 1),  # the lowest number among equals
        ({0: 0.5, 1: 0.5 - CPU_MARGIN / 2, 2: 0.5}, 0),  # within the margin: stays
        ({}, 0),  # /proc/stat unreadable: as before
    ],
)
def test_choose_loop_cpu(busy, expected):
    assert choose_loop_cpu([0, 1, 2], busy) == expected


def test_a_cpu_unknown_to_the_sample_is_never_chosen():
    assert choose_loop_cpu([0, 1], {0: 1.0}) == 0


def _spin() -> None:
    while True:
        pass


def test_single_cpu_of_an_allowed_list():
    assert _single_cpu("3") == 3
    assert _single_cpu("0-1") is None
    assert _single_cpu("0,2") is None


def _hog(cpus: set[int] | None):
    hog = multiprocessing.get_context("fork").Process(target=_spin, daemon=True)
    hog.start()
    if cpus is not None:
        os.sched_setaffinity(hog.pid, cpus)
    return hog


def test_pinned_load_counts_a_busy_loop_pinned_to_its_cpu_only():
    cpus = sorted(os.sched_getaffinity(0))
    hogs = [_hog({cpus[0]}), _hog(None)]  # one pinned, one free to run anywhere
    try:
        with_hogs = pinned_load(cpus, sample_s=0.5)
    finally:
        for hog in hogs:
            hog.terminate()
            hog.join()
    assert set(with_hogs) == set(cpus) and all(v >= 0.0 for v in with_hogs.values())
    # the pinned loop's share of its CPU is counted (>= 1/10 even beside others' work)
    assert with_hogs[cpus[0]] >= 0.1
