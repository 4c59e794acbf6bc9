"""Where a harvest episode's time goes: each stage of its loop in us per control step and share of the episode
(``HarvestEpisode.run(clock=...)``), and the real-time factor; projected features (the whole 6-stop row of
``configs/harvest_row.toml``, or with ``--quick`` one stop of 12 s) and, without ``--quick``, rendered images with
the YOLO detector (one stop, 20 s).

    python benchmarks/benchmarks_harvest.py [--quick] [--rendered-only]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RENDERED = ['sensor.source="rendered"', 'sensor.detector="yolo"']


def rows(quick: bool, rendered_only: bool = False) -> Iterator[tuple[str, float, str, str]]:
    from harvestvs.config import apply_overrides, from_dict, read_toml
    from harvestvs.trials.harvest import HarvestConfig, HarvestEpisode, HarvestStageTimes

    base = read_toml(ROOT / "configs" / "harvest_row.toml")
    modes: list[tuple[str, list[str], list[str]]] = []
    if not rendered_only:
        modes.append(("projected", ["stops=1", "max_duration=12"] if quick else [], []))
    if not quick:
        modes.append(("rendered", ["stops=1", "max_duration=20"], RENDERED))
    for mode, length, sets in modes:
        cfg = from_dict(HarvestConfig, apply_overrides(base, [*length, *sets]), mode)
        # the kernels loaded and the renderers warm: through the first approach
        warm = HarvestEpisode(from_dict(HarvestConfig, apply_overrides(base, ["stops=1", "max_duration=6", *sets])))
        try:
            warm.run()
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
        what = f"{mode}, {cfg.stops} stop{'s' if cfg.stops > 1 else ''}"
        for stage, total in clock.total.items():
            yield (
                f"harvest {what} stage: {stage}",
                1e6 * total / steps,
                "us/step",
                f"{100 * total / wall:.0f} % of the loop ({1e3 * cfg.gains.dt:g} ms steps)",
            )
        sim = res.metrics["episode_sim_s"]
        yield (f"harvest {what}: building the episode", build, "s", "scene, controllers, drop poses, apples in reach")
        target = 5 if mode == "projected" else 1
        yield (
            f"harvest {what}: real-time factor",
            sim / wall,
            "x",
            f"{sim:g} s simulated, both arms, one core; {res.metrics['apples_harvested']} apples; target >= {target}x",
        )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="one projected stop of 12 s only")
    p.add_argument("--rendered-only", action="store_true", help="only the rendered stop")
    args = p.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from run import print_table  # type: ignore[import-not-found]

    print_table(list(rows(args.quick, args.rendered_only)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
