"""Figures as in the paper (Fig. 4-7) and diagnostics, drawn from saved time series only.

Per run (``figures/`` of a run directory): image trajectories of the three features in the u-v
plane and in u-v-d, the RGB image error of feature 1, the joint torques, the depth error, the
normalized estimate norms and cond(Q_hat). For the reproduction: the same for the proposed and the
reference controller side by side, per motion.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from harvestvs.io import atomic_write_bytes
from harvestvs.robot.params import UR5

Series = Mapping[str, np.ndarray]
COLORS = ("tab:orange", "tab:cyan", "tab:purple")
TORQUE_LIMIT = UR5.torque_limit


def _save(fig: Figure, path: Path) -> Path:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _uv_axes(ax: plt.Axes, s: Series, title: str) -> None:
    y, yd = s["y"], s["y_d"]
    for j in range(3):
        ax.plot(yd[:, 3 * j], yd[:, 3 * j + 1], "--", color=COLORS[j], lw=1.0, label=f"desired {j + 1}")
        ax.plot(y[:, 3 * j], y[:, 3 * j + 1], "-", color=COLORS[j], lw=1.4, alpha=0.85, label=f"feature {j + 1}")
        ax.plot(y[0, 3 * j], y[0, 3 * j + 1], "o", color=COLORS[j], ms=4)
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.invert_yaxis()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.grid(alpha=0.3)


def _uvd_axes(ax: Any, s: Series, title: str) -> None:
    y, yd = s["y"], s["y_d"]
    for j in range(3):
        ax.plot(yd[:, 3 * j], yd[:, 3 * j + 1], yd[:, 3 * j + 2], "--", color=COLORS[j], lw=1.0)
        ax.plot(y[:, 3 * j], y[:, 3 * j + 1], y[:, 3 * j + 2], "-", color=COLORS[j], lw=1.3)
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_zlabel("d [mm]")
    ax.set_title(title)


def image_trajectories(s: Series, path: Path, title: str = "") -> Path:
    fig = plt.figure(figsize=(11, 4.6))
    _uv_axes(fig.add_subplot(1, 2, 1), s, f"{title} image plane".strip())
    fig.axes[0].legend(fontsize=7, ncol=2)
    _uvd_axes(fig.add_subplot(1, 2, 2, projection="3d"), s, "u-v-d")
    return _save(fig, path)


def feature1_error(runs: Mapping[str, Series], path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name, s in runs.items():
        e = s["y"][:, :2] - s["y_d"][:, :2]
        axes[0].plot(s["t"], e[:, 0], label=f"{name}")
        axes[1].plot(s["t"], e[:, 1], label=f"{name}")
    axes[0].set_ylabel("u error [px]")
    axes[1].set_ylabel("v error [px]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title("RGB image error of feature 1")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


def torques(s: Series, path: Path, title: str = "joint torques") -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    tau = s["tau"]
    for i in range(6):
        ax = axes[0] if i < 3 else axes[1]
        ax.plot(s["t"], tau[:, i], lw=1.0, label=f"joint {i + 1}")
    axes[0].axhline(TORQUE_LIMIT[0], color="k", lw=0.6, ls=":")
    axes[0].axhline(-TORQUE_LIMIT[0], color="k", lw=0.6, ls=":")
    axes[0].set_ylabel("torque [N m]")
    axes[1].set_ylabel("torque [N m]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    return _save(fig, path)


def depth_error(runs: Mapping[str, Series], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, s in runs.items():
        d = s["y"][:, 2::3] - s["y_d"][:, 2::3]
        ax.plot(s["t"], np.sqrt(np.mean(d**2, axis=1)), label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("RMS depth error [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def estimates(s: Series, path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    n = s["theta_norms"]
    for k, label in enumerate(("kinematic theta_k / theta_e", "mapping theta_m", "dynamic theta_d")):
        axes[0].plot(s["t"], n[:, k], label=label)
    axes[0].set_ylabel("||(theta - theta0) / s||")
    axes[0].set_title("normalized estimate drift (bounded by the projection box)")
    axes[1].semilogy(s["t"], s["cond_Q"])
    axes[1].set_ylabel("cond(Q_hat)")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def pr_curve(curve: Mapping[str, Sequence[float]], path: Path, title: str = "") -> Path:
    """Precision against recall of a detector (``curve`` from :func:`harvestvs.perception.evaluate.evaluate`)."""
    fig, ax = plt.subplots(figsize=(4.5, 4))
    ax.plot(curve["recall"], curve["precision"], lw=2)
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.02), ylim=(0, 1.02), title=title)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def overview(s: Series, label: str = "") -> Figure:
    """One figure of a run for a notebook or a report: the image plane, feature 1's error and the torques."""
    fig = plt.figure(figsize=(13, 4.2))
    _uv_axes(fig.add_subplot(1, 3, 1), s, f"{label} image plane".strip())
    ax = fig.add_subplot(1, 3, 2)
    e = s["y"][:, :2] - s["y_d"][:, :2]
    ax.plot(s["t"], e[:, 0], label="u")
    ax.plot(s["t"], e[:, 1], label="v")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("feature 1 error [px]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax = fig.add_subplot(1, 3, 3)
    for i in range(6):
        ax.plot(s["t"], s["tau"][:, i], lw=0.9, label=f"joint {i + 1}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("torque [N m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def run_figures(s: Series, out: Path, label: str = "") -> list[Path]:
    """All single-run figures into ``out``."""
    out = Path(out)
    return [
        image_trajectories(s, out / "image_trajectories.png", label),
        feature1_error({label or "run": s}, out / "feature1_error.png"),
        torques(s, out / "torques.png"),
        depth_error({label or "run": s}, out / "depth_error.png"),
        estimates(s, out / "estimates_cond.png"),
    ]


def comparison_figures(proposed: Series, reference: Series, motion: str, out: Path) -> list[Path]:
    """The paper's figure pairs for one motion: trajectories under both controllers; feature-1 error of
    both and the proposed controller's torques."""
    out = Path(out)
    fig = plt.figure(figsize=(11, 9))
    _uv_axes(fig.add_subplot(2, 2, 1), proposed, "proposed (hybrid)")
    fig.axes[0].legend(fontsize=7, ncol=2)
    _uv_axes(fig.add_subplot(2, 2, 2), reference, "reference (eye-in-hand)")
    _uvd_axes(fig.add_subplot(2, 2, 3, projection="3d"), proposed, "proposed, u-v-d")
    _uvd_axes(fig.add_subplot(2, 2, 4, projection="3d"), reference, "reference, u-v-d")
    fig.suptitle(f"Image trajectories of the feature points, {motion} motion of the target")
    paths = [_save(fig, out / f"{motion}_trajectories.png")]
    paths.append(feature1_error({"proposed": proposed, "reference": reference}, out / f"{motion}_feature1_error.png"))
    paths.append(
        torques(
            proposed, out / f"{motion}_torques_proposed.png", f"torques of the proposed controller, {motion} motion"
        )
    )
    paths.append(depth_error({"proposed": proposed, "reference": reference}, out / f"{motion}_depth_error.png"))
    return paths


AXIS_LABELS = {
    "sensor.pixel_noise": "pixel noise [px]",
    "sensor.depth_noise": "depth noise [mm per m$^2$]",
    "sensor.latency_frames": "latency [frames]",
    "sensor.rate_hz": "camera rate [Hz]",
    "motion.frequency": "fruit frequency [Hz]",
}


def _short(v: object) -> str:
    """A grid value as a legend entry (a long list as its length and ends)."""
    if isinstance(v, str) and v.startswith("["):
        try:
            v = json.loads(v)
        except ValueError:
            return str(v)
    if isinstance(v, list):
        return "[]" if not v else f"{len(v)} values, {v[0]}-{v[-1]}" if len(v) > 3 else str(v)
    return str(v)


def line_keys(grid: Mapping[str, object]) -> tuple[str, ...]:
    """The grid axes a robustness figure draws one line per value of: every one but ``seed`` (the band), the
    controller first."""
    keys = [k for k in grid if k != "seed"]
    return tuple(sorted(keys, key=lambda k: k != "controller")) or ("controller",)


def robustness(
    rows: Sequence[Mapping[str, object]],
    axes: Mapping[str, list[object]],
    path: Path,
    cap_px: float = 50.0,
    lines: Sequence[str] = ("controller",),
) -> Path:
    """One panel per one-at-a-time axis: steady RMS image error vs the axis value, one line per combination of the
    ``lines`` keys' values (the controller, and any other grid axis but the seed; median over seeds), the band from
    the best to the worst seed; unstable runs drawn at ``cap_px``."""
    keys = list(axes)
    fig, panels = plt.subplots(1, len(keys), figsize=(max(5.5, 3.3 * len(keys)), 3.4), squeeze=False)

    def line_of(r: Mapping[str, object]) -> tuple[str, ...]:
        return tuple(str(r.get(k, "run" if k == "controller" else "")) for k in lines)

    combos = sorted({line_of(r) for r in rows})
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    for ax, key in zip(panels[0], keys, strict=True):
        for ci, combo in enumerate(combos):
            xs, med, lo, hi = [], [], [], []
            for v in axes[key]:
                vals = []
                for r in rows:
                    if line_of(r) != combo or r.get(key) in (None, ""):
                        continue  # another line, or a trial that varied another key
                    if float(str(r[key])) != float(str(v)):
                        continue
                    rms = r.get("steady_rms_px")
                    ok = str(r.get("stable")).lower() == "true"
                    vals.append(min(float(str(rms)), cap_px) if ok and rms not in (None, "") else cap_px)
                if vals:
                    xs.append(float(str(v)))
                    med.append(float(np.median(vals)))
                    lo.append(float(np.min(vals)))
                    hi.append(float(np.max(vals)))
            color = colors[ci % len(colors)]
            label = ", ".join(
                c if k == "controller" else f"{k.rsplit('.', 1)[-1]} {_short(c)}"
                for k, c in zip(lines, combo, strict=True)
            )
            ax.plot(xs, med, "o-", color=color, label=label)
            ax.fill_between(xs, lo, hi, color=color, alpha=0.2)
        ax.set_yscale("log")
        ax.axhline(cap_px, color="k", lw=0.6, ls=":")
        ax.set_xlabel(AXIS_LABELS.get(key, key))
        ax.grid(alpha=0.3, which="both")
    panels[0][0].set_ylabel(f"steady RMS image error [px] (unstable = {cap_px:g})")
    panels[0][0].legend(fontsize=7)
    fig.suptitle("Robustness: one sensor or motion parameter at a time (median, band = best to worst seed)", fontsize=9)
    return _save(fig, path)


HARVEST_PHASES = ("idle", "view", "approach", "grasp", "pull", "place", "release")
HARVEST_COLORS = ("#bbbbbb", "#2870e6", "#ff8c00", "#00c850", "#00963c", "#aa3cc8", "#7828a0")


def harvest_timeline(s: Series, path: Path) -> Path:
    """A harvest episode from its saved series: each arm's phase over time (colour bands), the approach's image
    error [px] and the base position along the row [m]."""
    t = np.asarray(s["t"])
    phase = np.asarray(s["phase"]).astype(int)
    fig, axes = plt.subplots(3, 1, figsize=(11, 6.5), sharex=True, gridspec_kw={"height_ratios": [1.2, 2, 1]})
    ax = axes[0]
    for arm in range(phase.shape[1]):
        for k, color in enumerate(HARVEST_COLORS):
            on = phase[:, arm] == k
            if np.any(on):
                ax.fill_between(t, arm - 0.4, arm + 0.4, where=on, color=color, step="post", linewidth=0,
                                label=HARVEST_PHASES[k] if arm == 0 else None)  # fmt: skip
    ax.set_yticks([0, 1], ["left arm", "right arm"])
    ax.legend(ncol=7, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 1.45))
    err = np.asarray(s["image_error_px"])
    for arm in range(err.shape[1]):
        axes[1].plot(t, err[:, arm], lw=0.8, label=f"arm {arm}")
    axes[1].set_ylabel("approach RMS\nimage error [px]")
    axes[1].set_yscale("log")
    axes[1].legend(fontsize=8)
    axes[2].plot(t, s["base_x"], color="k", lw=1)
    axes[2].set_ylabel("base x [m]")
    axes[2].set_xlabel("time [s]")
    fig.tight_layout()
    return _save(fig, path)
