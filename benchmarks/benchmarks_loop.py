"""Benchmark rows for the controllers and the closed loop: controller step median [us], loop real-time factor."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator

import numpy as np

from run import median_time  # type: ignore[import-not-found]


def rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    sys.path.insert(0, "tests")
    from harvestvs.experiments.closed_loop import RunConfig, run_closed_loop
    from harvestvs.servo.controller import HybridController, Observation, ReferenceController
    from harvestvs.servo.estimates import initial_estimates
    from harvestvs.servo.trajectories import TrajectorySample
    from servo_fixtures import make_setup  # type: ignore[import-not-found]

    rng = np.random.default_rng(0)
    s = make_setup(rng)
    y, y_f = s.measure(s.q0, s.points(0.0, np.zeros(3)))
    est = initial_estimates(s.eih, s.fixed, rng)
    obs = Observation(0.0, s.q0, np.full(6, 0.1), y, y_f, np.full(9, 5.0))
    ref = TrajectorySample(y + 5.0, np.ones(9), np.zeros(9))
    for name, ctrl in (("hybrid", HybridController(est)), ("reference", ReferenceController(est))):
        ctrl.step(obs, ref)
        t = median_time(lambda c=ctrl: c.step(obs, ref), 300 if quick else 2000)
        yield (f"controller step ({name}, 3 points, 6 joints)", 1e6 * t, "us/step", "target <= 60 us (hybrid)")
    duration = 2.0 if quick else 5.0
    t0 = time.perf_counter()
    res = run_closed_loop(RunConfig(duration=duration))
    wall = time.perf_counter() - t0
    yield (
        "closed loop, ideal 30 Hz sensor, circle",
        duration / wall,
        "x realtime",
        f"{duration:g} s sim incl. scene build; target >= 10x",
    )
    del res
