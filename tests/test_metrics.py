"""metrics.py on synthetic series with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.studies.reproduce import ReproduceConfig, summarize
from harvestvs.trials.metrics import MAX_LOSS_S, compute_metrics, longest_run, moving_rms

DT = 0.01


def series(T: float = 10.0, err_px: float = 1.0):
    t = np.arange(0.0, T + 1e-9, DT)
    n = len(t)
    y_d = np.tile([320.0, 240.0, 500.0], 3)[None].repeat(n, 0)
    y = y_d.copy()
    y[:, 0::3] += err_px  # every feature off by err_px in u
    return {
        "t": t,
        "y": y,
        "y_d": y_d,
        "tau": np.ones((n, 6)),
        "saturated": np.zeros(n, bool),
        "cond_Q": np.full(n, 10.0),
        "features_ok": np.ones(n, bool),
        "in_image": np.ones(n, bool),
    }


def metrics(s, **kw):
    return compute_metrics(
        s["t"], s["y"], s["y_d"], s["tau"], s["saturated"], s["cond_Q"], s["features_ok"], True,
        in_image=s["in_image"], **kw,
    )  # fmt: skip


def test_constant_error_gives_its_rms_and_immediate_convergence():
    m = metrics(series(err_px=2.0))
    assert m["steady_rms_px"] == pytest.approx(2.0) and m["steady_max_px"] == pytest.approx(2.0)
    assert m["steady_rms_depth_mm"] == 0.0 and m["convergence_time_s"] == 0.0 and m["converged"]
    assert m["stable"] and m["features_lost_fraction"] == 0.0 and m["steady_undefined_samples"] == 0


def test_a_short_feature_loss_is_stable_a_long_one_is_not():
    s = series()
    s["features_ok"][300:305] = False  # 50 ms
    s["in_image"][300:305] = False
    m = metrics(s)
    assert m["stable"] and m["longest_loss_s"] == pytest.approx(0.05) and m["features_lost_fraction"] > 0
    s["features_ok"][300:360] = False  # 0.6 s > MAX_LOSS_S
    m = metrics(s)
    assert m["longest_loss_s"] > MAX_LOSS_S and not m["stable"]


def test_features_outside_the_image_still_count_with_their_true_error():
    """A diverged run whose features left the image reports its real error, not the visible samples' mean."""
    s = series(err_px=1.0)
    s["y"][600:, 0::3] += 20_000.0  # projected far outside the image
    s["in_image"][600:] = False
    m = metrics(s)
    assert m["steady_rms_px"] > 10_000 and not m["stable"] and m["out_of_image_fraction"] > 0.3


def test_a_feature_behind_the_camera_is_undefined_and_unstable():
    s = series()
    s["y"][700:710] = np.nan
    m = metrics(s)
    assert m["steady_undefined_samples"] == 10 and not m["stable"]
    assert np.isfinite(m["steady_rms_px"])  # of the defined samples, flagged by the count beside it


def test_late_convergence_time_and_never_converging():
    s = series(err_px=1.0)
    s["y"][:300, 0::3] += 30.0  # large error until t = 3 s
    m = metrics(s)
    assert 3.0 <= m["convergence_time_s"] <= 4.0 + 1e-9 and m["converged"]
    s["y"][:, 0::3] += 30.0
    m = metrics(s)
    assert np.isnan(m["convergence_time_s"]) and not m["converged"]


def test_non_finite_torque_is_unstable_and_bad_input_is_an_error():
    s = series()
    s["tau"][500] = np.nan
    assert not metrics(s)["stable"]
    with pytest.raises(ValueError, match="at least one"):
        compute_metrics(np.zeros(0), np.zeros((0, 9)), np.zeros((0, 9)), np.zeros((0, 6)), [], [], [], True)


def test_helpers():
    assert longest_run(np.array([0, 1, 1, 0, 1, 1, 1, 0], bool)) == 3 and longest_run(np.zeros(4, bool)) == 0
    t = np.arange(0, 3, 0.5)
    np.testing.assert_allclose(moving_rms(t, np.full(6, 4.0), 1.0), 2.0)


def test_summary_counts_converged_runs_and_unstable_ones():
    cfg = ReproduceConfig(seeds=3, motions=("circle",), controllers=("hybrid",))
    base = {"steady_rms_px": 1.0, "steady_rms_depth_mm": 1.0, "saturation_fraction": 0.0, "stable": True}
    results = {
        "circle_hybrid_s0": base | {"convergence_time_s": 2.0},
        "circle_hybrid_s1": base | {"convergence_time_s": 4.0},
        "circle_hybrid_s2": base | {"convergence_time_s": None, "steady_rms_px": None, "stable": False},
    }
    (row,) = summarize(cfg, results)
    assert row["converged_runs"] == 2 and row["convergence_time_s_mean"] == pytest.approx(3.0)
    assert row["convergence_time_s_max"] == pytest.approx(4.0)  # the worst converged run
    assert row["stable_runs"] == 2 and row["seeds"] == 3
    (partial,) = summarize(cfg, {k: v for k, v in results.items() if k != "circle_hybrid_s1"})
    assert partial["seeds"] == 2 and partial["seeds_planned"] == 3
