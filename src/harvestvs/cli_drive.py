"""The hardware-edge commands of the command line: ``drive`` and ``rerun`` (and ``run --rerun``).

harvestvs drive  [CONFIG] --arm sim|ur:ADDRESS [--mode torque|velocity] --camera sim|realsense[:EIH,FIXED]|file:REC.db3
                 [--duration S] [--out DIR] [--record REC.db3] [--rerun FILE.rrd] [--dry-run] [--yes]
harvestvs rerun  RUN_DIR [--out FILE.rrd]
"""

from __future__ import annotations

import argparse
import json
import signal
import time
from pathlib import Path
from typing import Any

from harvestvs.hardware.faults import FAULTS, inject
from harvestvs.hardware.faults import parse as parse_fault


def drive_config(args: argparse.Namespace) -> tuple[Any, Any]:
    """The run config and the ``[drive]`` table of CONFIG with ``--set`` applied (``drive.safety.*`` included)."""
    from harvestvs.cli import _base_dict, _split_tables
    from harvestvs.config import ConfigError, apply_overrides, from_dict, toml_value
    from harvestvs.trials.closed_loop import RunConfig
    from harvestvs.trials.drive import DriveConfig

    base, where = _base_dict(args.config)
    sets = [f"duration={toml_value(args.duration)}"] if args.duration is not None else []
    data = apply_overrides(base, sets + list(args.set or []), where)
    table = data.pop("drive", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: 'drive' must be a table, got {table!r}")
    data, _, _ = _split_tables(data, where)
    return from_dict(RunConfig, data, where), from_dict(DriveConfig, table, where, prefix="drive.")


def cmd_drive(args: argparse.Namespace) -> int:
    """The control loop on an arm and two cameras (the twin's, a RealSense pair, a recording), through the safety
    layer; a run directory like ``run``'s. Ctrl-C holds, ramps down and brakes."""
    from tqdm import tqdm

    from harvestvs.batches.rundir import locked, prepare, write_config, write_json, write_npz
    from harvestvs.config import dump_toml, to_dict
    from harvestvs.io import atomic_write_bytes
    from harvestvs.trials.drive import build_drive, dry_run

    cfg, dcfg = drive_config(args)
    for spec in args.inject or []:
        parse_fault(spec)  # a bad --inject is a one-line error before anything is built
    if args.camera is None:
        args.camera = "sim" if args.arm == "sim" else "realsense"
    from harvestvs.cli import _announce_compile

    _announce_compile()
    t_build = time.perf_counter()
    d = build_drive(cfg, dcfg, args.arm, args.camera, args.mode)
    try:
        if args.dry_run:
            found = dry_run(d)
            print("\n".join(f"{k}: {json.dumps(v)}" for k, v in found.items()))
            print(
                f"dry run: {'ready' if found['ready'] else 'NOT ready'} to servo ({time.perf_counter() - t_build:.1f} s); nothing moved"
            )
            return 0 if found["ready"] else 1
        if args.arm.startswith("ur:") and not args.yes:
            answer = input(f"enable the arm at {args.arm[3:]} ({args.mode} mode)? type yes: ")
            if answer.strip() != "yes":
                print("not enabled; nothing moved")
                return 1
        notes = [inject(d.loop, spec) for spec in args.inject or []]
        recorder = None
        if args.record:
            from harvestvs.hardware.realsense import RealSenseRecorder
            from harvestvs.sim.twin_io import DEPTH_UNIT_M

            # what the cameras report: a device its own, the twin its true cameras (a factory calibration)
            intr = {k: v[0] for k, v in d.cameras.nominal.items()} or {
                "eih": d.true_cameras[0].intrinsics,
                "fixed": d.true_cameras[1].intrinsics,
            }
            recorder = RealSenseRecorder(args.record, intr, DEPTH_UNIT_M, fps=round(cfg.sensor.rate_hz))
            d.loop.on_capture = recorder.write
        out = Path(args.out)
        with locked(out) as out:
            prepare(out)
            write_config(
                out, cfg, {"arm": args.arm, "camera": args.camera, "mode": args.mode, "inject": notes, "drive": dcfg}
            )
            header = f"# replay with `harvestvs drive {out / 'config.toml'} --arm {args.arm} --camera {args.camera}`\n"
            atomic_write_bytes(
                out / "config.toml", (header + dump_toml({**to_dict(cfg), "drive": to_dict(dcfg)})).encode()
            )
            previous = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, lambda *_: d.loop.request_stop())  # Ctrl-C: hold, ramp down, brake
            try:
                with tqdm(total=100, desc=f"drive {args.arm} / {args.camera}", unit="%", disable=args.quiet) as bar:
                    result = d.loop.run(cfg.duration, lambda f: bar.update(round(100 * f) - bar.n))
            finally:
                signal.signal(signal.SIGINT, previous)
                if recorder is not None:
                    recorder.close()
            write_npz(out / "trajectory.npz", result.series)
            lines = ["t,state,reason"] + [f"{e.t:.4f},{e.state},{e.reason.replace(',', ';')}" for e in result.events]
            atomic_write_bytes(out / "safety.csv", ("\n".join(lines) + "\n").encode())
            if args.rerun:
                from harvestvs.viz.rerun_log import RerunLog

                log = RerunLog(args.rerun, d.calibration.eih, d.calibration.fixed)
                log.series(result.series)
                log.close()
            if recorder is not None:
                result.metrics["recorded_captures"] = recorder.written
            write_json(out / "metrics.json", result.metrics)
    finally:
        d.close()
    m = result.metrics
    print(
        json.dumps(
            {
                k: m[k]
                for k in (
                    "duration_s",
                    "frames",
                    "frames_dropped",
                    "true_rms_px",
                    "estimated_rms_px",
                    "final_state",
                    "safety_events",
                    "overruns",
                )
            },
            indent=1,
        )
    )
    print("safety: " + "; ".join(f"{e.t:.2f} s {e.state} ({e.reason})" for e in result.events))
    extra = ", ".join(x for x in (args.record, args.rerun) if x)
    print(
        f"wrote {out}/ (config.json, config.toml, trajectory.npz, safety.csv, metrics.json){' and ' + extra if extra else ''}"
    )
    return 0


def cmd_rerun(args: argparse.Namespace) -> int:
    """A run directory as a ``.rrd`` to scrub through in the rerun viewer (``rerun FILE.rrd``)."""
    from harvestvs.batches.rundir import RunDirError, load_run

    root = Path(args.run_dir)
    if not (root / "trajectory.npz").is_file():
        raise RunDirError(f"{root}: not a run directory (no trajectory.npz)")
    result = load_run(root)
    out = Path(args.out) if args.out else root / "run.rrd"
    t0 = time.perf_counter()
    log_run_series(result.config, result.series, out)
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s); open it with `rerun {out}`"
    )
    return 0


def log_run_series(
    cfg: Any, series: dict[str, Any], out: Path, images: list[tuple[float, str, Any, Any]] | None = None
) -> None:
    """Log a run's series (and captured images) with the twin's true cameras of its scene."""
    from dataclasses import replace

    from harvestvs.sim.scene import build_orchard
    from harvestvs.trials.closed_loop import true_cameras
    from harvestvs.viz.rerun_log import RerunLog

    orchard = build_orchard(replace(cfg.scene, seed=cfg.scene_seed))
    eih, fixed = true_cameras(orchard, orchard.make_data(), cfg.scene.target_arm)
    log = RerunLog(out, eih, fixed)
    try:
        for t, cam, rgb, box in images or []:
            log.image(t, cam, rgb, box)
        log.series(series)
    finally:
        log.close()


def add_parsers(sub: Any, number: Any) -> None:
    dr = sub.add_parser("drive", help="the control loop on an arm and two cameras, through the safety layer")
    dr.add_argument("config", nargs="?", default=None, help="run config TOML, with an optional [drive] table")
    dr.add_argument("--arm", default="sim", help="sim (the twin) or ur:ADDRESS (ur_rtde; the ur extra)")
    dr.add_argument(
        "--mode",
        choices=["torque", "velocity"],
        default="torque",
        help="torque (e-Series directTorque) or velocity (speedJ)",
    )
    dr.add_argument(
        "--camera",
        default=None,
        help="sim, realsense[:EIH_SERIAL,FIXED_SERIAL] or file:RECORDING.db3 (default: sim for "
        "--arm sim, realsense otherwise)",
    )
    dr.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (repeatable)")
    dr.add_argument("--duration", type=number(float, 0.01, 3600), default=None, help="seconds to servo (default 20)")
    dr.add_argument("--out", default="runs/drive", help="run directory")
    dr.add_argument(
        "--record", default=None, metavar="REC.db3", help="also record both cameras' frames (realsense extra)"
    )
    dr.add_argument("--rerun", default=None, metavar="FILE.rrd", help="also write a rerun recording (viz extra)")
    dr.add_argument("--inject", action="append", metavar="FAULT@T", help=f"inject a fault: {', '.join(FAULTS)}")
    dr.add_argument(
        "--dry-run", action="store_true", help="read the arm and cameras, print what it would servo on, move nothing"
    )
    dr.add_argument("--yes", action="store_true", help="a real arm: enable without asking")
    dr.add_argument("--quiet", action="store_true", help="no progress bar")
    dr.set_defaults(func=cmd_drive)

    rr = sub.add_parser("rerun", help="write a run directory as a rerun recording (.rrd) to scrub through")
    rr.add_argument("run_dir", help="a `harvestvs run` directory")
    rr.add_argument("--out", default=None, metavar="FILE.rrd", help="default RUN_DIR/run.rrd")
    rr.set_defaults(func=cmd_rerun)
