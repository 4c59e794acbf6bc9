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
