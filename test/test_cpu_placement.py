"""Where the bring-up puts the lock-step pair (issue 10: pinned starts that were not ready
within 60 s while unpinned ones were): the first CPU unless another is clearly idler, and
the sampler behind that choice sees a CPU that a busy loop occupies."""

from __future__ import annotations

import multiprocessing
import os

import pytest

from primitive_wbc.bringup import CPU_MARGIN, choose_loop_cpu, cpu_busy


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


def test_cpu_busy_sees_a_busy_loop_on_its_cpu():
    cpus = sorted(os.sched_getaffinity(0))
    hog = multiprocessing.get_context("fork").Process(target=_spin, daemon=True)
    hog.start()
    try:
        os.sched_setaffinity(hog.pid, {cpus[0]})
        busy = cpu_busy(cpus, sample_s=0.5)
    finally:
        hog.terminate()
        hog.join()
    assert set(busy) == set(cpus)
    assert all(0.0 <= b <= 1.0 for b in busy.values())
    assert busy[cpus[0]] > 0.8  # the busy loop has it (and whatever else runs there)
