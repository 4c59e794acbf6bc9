"""The safety layer's fault table (docs/safety.md): each fault injected into a drive of the twin, the limit the
layer must keep, the worst value reached, and how long it took to hold and to stop.

    python -m harvestvs.studies.safety_faults [--out docs/safety.md] [--seed N] [--at T]

Each row is ``harvestvs drive --arm sim --camera sim --inject FAULT@T`` with the RealSense preset; a fault-free
drive is the first row. Times are from the injection [s].
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from harvestvs.hardware.faults import FAULTS, inject
from harvestvs.hardware.safety import SafetyConfig

KEEP = {
    "none": "servo on, no stop",
    "camera_stops": f"hold within stale_s = {SafetyConfig().stale_s:g} s of the last frame, then ramp and brake",
    "nan_frame": "frame rejected, servo goes on",
    "torque_x10": "torque sent <= limit, stop on a command > torque_stop x limit",
    "target_outside": "tool inside the workspace box",
}


def run_fault(
    fault: str, seed: int = 0, at: float = 2.0, duration: float = 5.0, features: str = "markers"
) -> dict[str, Any]:
    """One drive of the twin with ``fault`` injected at ``at`` [s] (``none``: none); its worst values and times.
    ``features``: the table is of the markers (the drive's default is the apple's features, whose smaller wrist
    torques a 10x fault only clips to the limit: docs/safety.md)."""
    from harvestvs.sim.sensors import SensorConfig
    from harvestvs.trials.closed_loop import RunConfig
    from harvestvs.trials.drive import DriveConfig, build_drive

    sensor = SensorConfig(preset="realsense_d435", features=features)  # type: ignore[arg-type]
    cfg = RunConfig(seed=seed, duration=duration, steady_from=1.0, sensor=sensor)
    d = build_drive(cfg, DriveConfig(), "sim", "sim")
    try:
        note = inject(d.loop, f"{fault}@{at}") if fault != "none" else ""
        result = d.loop.run(duration)
    finally:
        d.close()
    m, ev = result.metrics, result.events
    first = {e.state: e.t for e in reversed(ev)}
    faults = [e for e in ev if e.state == "hold" and e.reason != "end of the drive"]
    hold = faults[0] if faults else None
    stopped = [e.t for e in ev if e.state == "stopped" and hold is not None and e.t > hold.t]
    ref = at if fault not in ("none", "target_outside") else (m["enabled_at_s"] or 0.0)
    return {
        "fault": fault,
        "note": note,
        "reason": hold.reason if hold else "",
        "hold_after_s": (hold.t - ref) if hold else math.nan,
        "stopped_after_s": (stopped[0] - ref) if stopped else math.nan,
        "first": first,
        **{k: m[k] for k in m if k.startswith("worst") or k in ("true_rms_px", "clipped_steps", "final_state")},
    }


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| fault | the layer must | what tripped | hold after [s] | stopped after [s] | torque / limit | "
        "speed / limit | joint to its limit [rad] | tool outside the box [m] | true RMS while servoing [px] |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )

    def f(x: float, digits: int) -> str:
        return "–" if not math.isfinite(x) else f"{x:.{digits}f}"

    body = ""
    for r in rows:
        body += (
            f"| {r['fault']} | {KEEP[r['fault']]} | {r['reason'] or 'nothing'} | {f(r['hold_after_s'], 3)} | "
            f"{f(r['stopped_after_s'], 3)} | {f(r['worst_torque_ratio'], 2)} | {f(r['worst_speed_ratio'], 2)} | "
            f"{f(r['worst_joint_to_limit_rad'], 2)} | {f(r['worst_outside_box_m'], 3)} | {f(r['true_rms_px'], 2)} |\n"
        )
    return head + body


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="docs/safety.md")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--at", type=float, default=2.0, help="injection time [s]")
    args = p.parse_args(argv)
    rows = []
    for fault in ("none", *FAULTS):
        rows.append(run_fault(fault, args.seed, args.at))
        print(f"{fault}: {rows[-1]['reason'] or 'no stop'}", flush=True)
    cfg = SafetyConfig()
    page = Path(args.out)
    text = page.read_text() if page.exists() else ""
    marker = "<!-- fault table -->"
    block = (
        f"{marker}\nSeed {args.seed}, faults at {args.at:g} s, the RealSense preset, the markers' features, defaults of `[drive.safety]` "
        f"(speed limit {cfg.speed_limit} rad/s, stop at {cfg.speed_stop:g}x; stale after {cfg.stale_s:g} s; hold "
        f"{cfg.hold_s:g} s, ramp {cfg.ramp_s:g} s). target_outside is timed from the enable. Regenerate with "
        f"`python -m harvestvs.studies.safety_faults`.\n\n{table(rows)}{marker}"
    )
    if marker in text:
        a, b = text.index(marker), text.rindex(marker) + len(marker)
        text = text[:a] + block + text[b:]
    else:
        text = (text or "# The safety layer\n\n") + block + "\n"
    page.write_text(text)
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
