"""The loop's compute per tick: the wall clock every tick, the CPU clock on a sample."""

from __future__ import annotations

import numpy as np

from hvfc_viewer.sim.events import CPU_EVERY, TIMED_TICKS, TickTimes


def test_cpu_clock_read_on_one_tick_in_cpu_every():
    times = TickTimes()
    sampled = []
    for k in range(5 * CPU_EVERY + 3):
        began = times.cpu_start()
        sampled.append(began >= 0.0)
        times.add(1e-6 * (k + 1), began)
    assert [k for k, s in enumerate(sampled) if s] == [0, 16, 32, 48, 64, 80]
    np.testing.assert_allclose(times.times(), 1e-6 * np.arange(1, 5 * CPU_EVERY + 4))
    cpu = times.times(cpu=True)
    assert cpu.shape == (6,) and np.all(cpu >= 0.0) and np.all(cpu < 0.1)


def test_times_keep_the_last_ticks_oldest_first():
    times = TickTimes()
    n = TIMED_TICKS + 5 * CPU_EVERY
    for k in range(n):
        times.add(float(k), times.cpu_start())
    wall = times.times()
    assert wall.shape == (TIMED_TICKS,)
    assert wall[0] == 5 * CPU_EVERY and wall[-1] == n - 1
    assert times.times(cpu=True).shape == (TIMED_TICKS // CPU_EVERY,)
