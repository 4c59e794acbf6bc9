"""Where a harvest episode's time goes: each stage of its loop in us per control step and share of the episode
(``HarvestEpisode.run(clock=...)``), for the projected features (and, without ``--quick``, rendered images)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    from harvestvs.config import apply_overrides, from_dict, read_toml
    from harvestvs.trials.harvest import HarvestConfig, HarvestEpisode, HarvestStageTimes

    base = read_toml(ROOT / "configs" / "harvest_row.toml")
    modes = [("projected", [])]
    if not quick:
        modes.append(("rendered", ['sensor.source="rendered"', 'sensor.detector="yolo"']))
    duration = 6.0 if quick else 20.0
    for mode, sets in modes:
        cfg = from_dict(HarvestConfig, apply_overrides(base, ["stops=1", f"max_duration={duration}", *sets]), mode)
        warm = HarvestEpisode(from_dict(HarvestConfig, apply_overrides(base, ["stops=1", "max_duration=0.5", *sets])))
        try:
            warm.run()  # the kernels loaded, the first frames rendered
        finally:
            warm.close()
        t0 = time.perf_counter()
        ep = HarvestEpisode(cfg)
        build = time.perf_counter() - t0
        clock = HarvestStageTimes()
        try:
            t1 = time.perf_counter()
            res = ep.run(clock=clock)
            wall = time.perf_counter() - t1
        finally:
            ep.close()
        steps = max(1, round(res.metrics["episode_sim_s"] / cfg.gains.dt))
        for stage, total in clock.total.items():
            yield (
                f"harvest {mode} stage: {stage}",
                1e6 * total / steps,
                "us/step",
                f"{100 * total / wall:.0f} % of the loop",
            )
        sim = res.metrics["episode_sim_s"]
        yield (f"harvest {mode}: building the episode", build, "s", "scene, controllers, drop poses")
        yield (
            f"harvest {mode}: real-time factor",
            sim / wall,
            "x",
            f"{sim:g} s of one stop, both arms; target >= 5x" if mode == "projected" else f"{sim:g} s; target >= 1x",
        )
