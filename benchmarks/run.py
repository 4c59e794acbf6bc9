"""harvestvs benchmarks: one entry point, one table.

    python benchmarks/run.py [--quick]

Rows: physics steps per second of the full orchard (both arms held), render frames per
second (RGB + depth) at 640x480 and 424x240 for each headless GL backend that works here
(each backend in its own process, since MuJoCo picks one per process), and per-call times of
the controller's model pieces, the closed loop, perception (detectors, the rendered sensor, the
closed loop on rendered images), and a harvest episode's stages and real-time factor (the whole projected
row, one rendered stop; ``benchmarks/benchmarks_harvest.py``). Times are medians over repeated calls on this
machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def median_time(fn: Callable[[], object], n: int, repeat: int = 5) -> float:
    """Median over ``repeat`` batches of the mean time [s] of ``n`` calls."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t0) / n)
    return float(np.median(out))


def bench_physics(quick: bool) -> list[tuple[str, float, str, str]]:
    import mujoco

    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.holding import ArmHolder
    from harvestvs.sim.scene import build_orchard

    rows = []
    for sleep in (False, True):
        orchard = build_orchard(SceneConfig(sleep=sleep))
        data = orchard.make_data()
        holders = [ArmHolder(orchard, k) for k in range(2)]

        def step(
            data: mujoco.MjData = data, holders: list[ArmHolder] = holders, m: mujoco.MjModel = orchard.model
        ) -> None:
            for h in holders:
                h.apply(data)
            mujoco.mj_step(m, data)

        for _ in range(1000):  # let what rests settle (and, with sleep, fall asleep)
            step()
        t = median_time(step, 200 if quick else 1000)
        label = "resting bodies asleep" if sleep else "everything awake"
        rows.append((f"physics: full orchard mj_step, {label}", 1.0 / t, "steps/s", f"{orchard.model.nv} dof, dt 1 ms"))
    return rows


def bench_render_in_this_process(quick: bool) -> list[tuple[str, float, str, str]]:
    import dataclasses

    from harvestvs.camera import Intrinsics
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.render import Renderer
    from harvestvs.sim.scene import build_orchard

    backend = os.environ.get("MUJOCO_GL", "?")
    rows = []
    for w, h in ((640, 480), (424, 240)):
        cfg = dataclasses.replace(SceneConfig(), eih_intrinsics=Intrinsics.d435i(w, h))
        orchard = build_orchard(cfg)
        data = orchard.make_data()
        with Renderer(orchard.model) as r:
            r.render(data, "right_eih_cam")
            t = median_time(lambda r=r, data=data: r.render(data, "right_eih_cam", depth=True), 5 if quick else 20, 3)
        rows.append((f"render RGB+depth {w}x{h} [{backend}]", 1.0 / t, "frames/s", "eye-in-hand camera"))
    return rows


def bench_render(quick: bool) -> list[tuple[str, float, str, str]]:
    from harvestvs._gl import available_backends

    rows: list[tuple[str, float, str, str]] = []
    for backend in available_backends():
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        cmd = [sys.executable, __file__, "--render-only"] + (["--quick"] if quick else [])
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            rows.append(
                (f"render [{backend}]", float("nan"), "frames/s", "backend failed: " + res.stderr.strip()[-80:])
            )
            continue
        rows.extend(tuple(r) for r in json.loads(res.stdout.strip().splitlines()[-1]))
    return rows


def bench_models(quick: bool) -> list[tuple[str, float, str, str]]:
    from benchmarks_models import rows as model_rows  # type: ignore[import-not-found]

    return list(model_rows(quick))


def bench_loop(quick: bool) -> list[tuple[str, float, str, str]]:
    from benchmarks_loop import rows as loop_rows  # type: ignore[import-not-found]

    return list(loop_rows(quick))


def bench_perception(quick: bool) -> list[tuple[str, float, str, str]]:
    from benchmarks_perception import rows as perception_rows  # type: ignore[import-not-found]

    return list(perception_rows(quick))


def print_table(rows: list[tuple[str, float, str, str]]) -> None:
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  {'value':>12}  {'unit':<9}  note")
    print("-" * (w + 40))
    for name, val, unit, note in rows:
        print(f"{name:<{w}}  {val:>12.4g}  {unit:<9}  {note}")


def bench_harvest(quick: bool) -> list[tuple[str, float, str, str]]:
    from benchmarks_harvest import rows as harvest_rows  # type: ignore[import-not-found]

    return list(harvest_rows(quick))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--render-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    sys.path.insert(0, os.path.join(ROOT, "src"))
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import harvestvs  # noqa: F401  (GL backend before mujoco)

    if args.render_only:
        print(json.dumps(bench_render_in_this_process(args.quick)))
        return 0
    rows = bench_physics(args.quick) + bench_render(args.quick) + bench_models(args.quick) + bench_loop(args.quick)
    rows += bench_perception(args.quick) + bench_harvest(args.quick)
    print_table(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
