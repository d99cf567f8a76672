"""The control thread's warm-up of the compiled step in its spin (``LoopOptions.warm``), without links.

A virtual clock (1 us per read, a warm 20 us) makes the checks independent of the machine's scheduler.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from companion.runtime.loop import WARM_MARGIN_NS, ControlLoop, LoopOptions

US = 1_000


class Clock:
    """A clock that advances 1 us per read; ``warm`` advances it by its duration."""

    def __init__(self) -> None:
        self.now = 0

    def __call__(self) -> int:
        self.now += US
        return self.now


def _fake_loop(clock: Clock, warm_ns: int) -> tuple[SimpleNamespace, list[tuple[int, int]]]:
    """What ``_warm_in_spin`` reads, with a warm of ``warm_ns`` that logs (its start, the estimate then) [ns]."""
    starts: list[tuple[int, int]] = []

    def warm() -> None:
        starts.append((clock.now, fake._warm_est_ns))
        clock.now += warm_ns

    fake = SimpleNamespace(commander=SimpleNamespace(controller=SimpleNamespace(warm=warm)), _warm_est_ns=100 * US)
    return fake, starts


def test_default_is_one_warm_as_the_thread_wakes():
    assert LoopOptions().warm == "wake"
    clock = Clock()
    fake, starts = _fake_loop(clock, 20 * US)
    ControlLoop._warm_in_spin(fake, "wake", clock.now + 300 * US, clock)
    assert len(starts) == 1


@pytest.mark.parametrize("mode", ["late", "spin"])
def test_late_and_spin_start_a_warm_only_when_it_ends_before_the_deadline(mode):
    clock = Clock()
    fake, starts = _fake_loop(clock, 20 * US)
    counts = []
    for _ in range(20):
        deadline = clock.now + 300 * US
        n = len(starts)
        ControlLoop._warm_in_spin(fake, mode, deadline, clock)
        counts.append(len(starts) - n)
        assert clock.now <= deadline  # returned before the deadline: the cycle starts on time
        assert all(t0 + 20 * US <= deadline - WARM_MARGIN_NS for t0, _ in starts[n:])  # each ended in time
        assert all(t0 <= deadline - est - WARM_MARGIN_NS for t0, est in starts[n:])
        if mode == "late":  # one warm, late: within one margin of its latest start
            assert counts[-1] == 1
            t0, est = starts[-1]
            assert t0 >= deadline - est - 2 * WARM_MARGIN_NS - US
    if mode == "spin":
        assert min(counts[5:]) >= 10  # again and again through the 300 us spin
    assert 20 * US <= fake._warm_est_ns <= 22 * US  # down to the warm's duration (and one clock read)


@pytest.mark.parametrize("mode", ["late", "spin"])
def test_one_long_warm_does_not_stop_the_warm_up(mode):
    clock = Clock()
    fake, starts = _fake_loop(clock, 20 * US)
    fake._warm_est_ns = 2_000 * US  # as after a warm preempted for 2 ms: none fits a 300 us spin
    spins = 0
    while not starts:
        ControlLoop._warm_in_spin(fake, mode, clock.now + 300 * US, clock)
        spins += 1
        assert spins < 50  # the estimate decays in spins without a warm
    assert fake._warm_est_ns < 300 * US


def test_no_warm_when_none_fits_before_the_deadline():
    clock = Clock()
    fake, starts = _fake_loop(clock, 20 * US)
    for mode in ("late", "spin"):
        fake._warm_est_ns = 100 * US
        ControlLoop._warm_in_spin(fake, mode, clock.now + 50 * US, clock)  # estimate 100 us: no room
    assert starts == []
