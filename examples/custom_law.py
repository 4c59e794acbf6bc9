"""Try your own adaptive law: subclass the stock one and hand the class to the controller.

    python examples/custom_law.py [--duration S] [--seed N]

The stock laws (:mod:`harvestvs.servo.laws`) run as one compiled control step; a controller given any other law
class runs the readable step (``readable_step``), which calls the law objects, so the variant below is what runs.
Here: the kinematic law (eq18) with its step scaled by ``SCALE`` -- replace ``direction`` (or ``update``) with
your law. The run is the paper's circle experiment with the default sensor; it prints both runs' image error.
"""

from __future__ import annotations

import argparse

from harvestvs.servo.laws import KinematicLaw
from harvestvs.servo.parameterization import ArmState
from harvestvs.transforms import Array
from harvestvs.trials.closed_loop import RunConfig, run_closed_loop

SCALE = 3.0
"""How much faster than eq18 the variant adapts theta_k."""


class FasterKinematicLaw(KinematicLaw):
    """eq18 with ``SCALE`` times the step: ``theta_k_dot = SCALE Psi_k^-1 Y(q, y, y_f, q_dot)^T K1 e``."""

    def direction(self, arm: ArmState, y: Array, y_f: Array, dq: Array, K1_e: Array) -> Array:
        return SCALE * super().direction(arm, y, y_f, dq, K1_e)


def compare(duration: float = 8.0, seed: int = 0) -> dict[str, float]:
    """The steady RMS image error [px] of the stock and the variant law on the same run."""
    cfg = RunConfig(duration=duration, seed=seed, steady_from=min(5.0, duration / 2))
    stock = run_closed_loop(cfg).metrics["steady_rms_px"]
    variant = run_closed_loop(cfg, laws={"kinematic": FasterKinematicLaw}).metrics["steady_rms_px"]
    return {"stock_px": float(stock), "variant_px": float(variant)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=8.0, help="simulated seconds per run (default 8)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    r = compare(a.duration, a.seed)
    print(f"stock eq18: {r['stock_px']:.3f} px; {SCALE:g}x eq18: {r['variant_px']:.3f} px (steady RMS image error)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
