"""The ``harvestvs`` command line: one thin entry point per command, each with a testable ``main``."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import harvestvs

log = logging.getLogger("harvestvs")


def cmd_scene(args: argparse.Namespace) -> int:
    """Build the orchard and write a PNG per camera (plus depth) and optionally the compiled XML."""
    import numpy as np

    from harvestvs.io import atomic_write_bytes, write_png
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.render import Renderer
    from harvestvs.sim.scene import build_orchard

    cfg = SceneConfig(seed=args.seed, apples_per_tree=args.apples_per_tree)
    orchard = build_orchard(cfg)
    data = orchard.make_data()
    if args.settle > 0:
        from harvestvs.sim.holding import hold_arms

        hold_arms(orchard, data, duration=args.settle)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.export_xml:
        xml = Path(args.export_xml)
        xml.parent.mkdir(parents=True, exist_ok=True)
        # the model comes from MjSpec, not an XML file, so mj_saveLastXML has nothing to save: the
        # spec writes the same compiled model (meshes inline) and it reloads with MjModel.from_xml_path
        atomic_write_bytes(xml, orchard.spec.to_xml().encode())
        print(f"wrote {xml}")
    with Renderer(orchard.model) as renderer:
        for name in orchard.cameras:
            frame = renderer.render(data, name, depth=True)
            write_png(out / f"{name}.png", frame.rgb)
            if name != "overview":
                d = frame.depth
                lo, hi = float(d.min()), 3.0  # near = white, 3 m and beyond = black
                img = (255 * (1.0 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1))).astype(np.uint8)
                write_png(out / f"{name}_depth.png", img)
                np.save(out / f"{name}_depth.npy", frame.depth)
    print(f"wrote {len(orchard.cameras)} camera views of seed {cfg.seed} to {out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """One closed-loop run: DIR/config.json first, then trajectory.npz and metrics.json."""
    import dataclasses
    import json

    from tqdm import tqdm

    from harvestvs.experiments.closed_loop import RunConfig, run_closed_loop
    from harvestvs.experiments.rundir import write_config, write_result
    from harvestvs.sim.motions import MotionConfig

    cfg = RunConfig(
        controller=args.controller, seed=args.seed, duration=args.duration, motion=MotionConfig(kind=args.motion)
    )
    if args.motion == "static" and args.trajectory is None:
        cfg = dataclasses.replace(cfg, trajectory="spiral")
    if args.trajectory is not None:
        cfg = dataclasses.replace(cfg, trajectory=args.trajectory)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").unlink(missing_ok=True)  # a stale result must not look like this run's
    write_config(out, cfg)
    with tqdm(
        total=100, desc=f"{cfg.controller}/{cfg.motion.kind}/seed {cfg.seed}", unit="%", disable=args.quiet
    ) as bar:

        def progress(frac: float) -> None:
            bar.update(round(100 * frac) - bar.n)

        result = run_closed_loop(cfg, progress)
    write_result(out, result)
    keys = (
        "steady_rms_px",
        "steady_rms_depth_mm",
        "convergence_time_s",
        "saturation_fraction",
        "stable",
        "wall_time_s",
    )
    print(json.dumps({k: result.metrics[k] for k in keys}, indent=1))
    print(f"wrote {out}/metrics.json and trajectory.npz")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="harvestvs", description=__doc__)
    p.add_argument("--version", action="version", version=f"harvestvs {harvestvs.__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("scene", help="render the orchard digital twin from every camera")
    s.add_argument("--seed", type=int, default=0, help="scene seed (layout, apple shapes and colours)")
    s.add_argument("--out", default="out/scene", help="output folder for the PNGs")
    s.add_argument("--export-xml", default=None, metavar="PATH", help="also write the compiled model as MJCF")
    s.add_argument("--apples-per-tree", type=int, default=5)
    s.add_argument("--settle", type=float, default=0.5, help="seconds of simulation (arms held) before rendering")
    s.set_defaults(func=cmd_scene)
    r = sub.add_parser("run", help="one closed-loop visual-servoing run in the orchard")
    r.add_argument("--controller", choices=["hybrid", "reference", "oracle"], default="hybrid")
    r.add_argument("--motion", choices=["circle", "rectangle", "static"], default="circle")
    r.add_argument("--trajectory", choices=["spiral", "static"], default=None, help="desired image (default: spiral)")
    r.add_argument("--seed", type=int, default=0, help="scene and initial-estimate seed")
    r.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    r.add_argument("--out", default="runs/run", help="run directory")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args))
    except (ValueError, KeyError, FileNotFoundError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"harvestvs {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except harvestvs._gl.RenderBackendError as err:
        print(f"harvestvs {args.command}: error: {err}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    raise SystemExit(main())
