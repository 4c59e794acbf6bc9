"""Harvest episodes in the twin: a pick cycle that really ends in the bin, failures that are handled and
logged, the run directory of ``harvestvs harvest``, and every harvest config key reaching the episode."""

from __future__ import annotations

import csv
import json
from functools import cache
from typing import Any

import numpy as np
import pytest

from config_leaves import leaves
from harvestvs.cli import main
from harvestvs.config import ConfigError, apply_overrides, from_dict
from harvestvs.servo.estimates import Uncertainty
from harvestvs.trials.harvest import HarvestConfig, HarvestEpisode, HarvestResult, run_harvest

pytestmark = pytest.mark.slow

NOMINAL_BELIEF = {"uncertainty.intrinsics": 0.05, "uncertainty.rotation_deg": 3.0, "uncertainty.translation_m": 0.02}
"""A datasheet-and-CAD calibration (``NOMINAL``): the first fruit is in view from the view pose, no search needed."""
SHORT = {"stops": 1, "max_duration": 9.5} | NOMINAL_BELIEF
"""One stop, long enough for each arm's first pick cycle (~8 s with the 0.5 s settle)."""


def _cfg(overrides: dict[str, Any]) -> HarvestConfig:
    return from_dict(HarvestConfig, apply_overrides({}, [f"{k}={json.dumps(v)}" for k, v in overrides.items()]))


@cache
def _run(key: str) -> HarvestResult:
    return run_harvest(_cfg(json.loads(key)))


def run(overrides: dict[str, Any]) -> HarvestResult:
    return _run(json.dumps(overrides, sort_keys=True))


def test_a_pick_cycle_ends_with_the_apple_in_the_bin():
    res = run(SHORT)
    m = res.metrics
    assert m["apples_harvested"] >= 2 and m["apples_reported_harvested"] == m["apples_harvested"]
    assert m["collisions"]["arm_arm"] == 0 and m["collisions"]["arm_wire"] == 0 and m["dropped_outside_bin"] == 0
    done = [r for r in res.records if r["outcome"] == "harvested"]
    assert {r["arm"] for r in done} == {0, 1}  # both arms picked
    for arm in (0, 1):
        seq = [e[3] for e in res.events if e[1] == arm]
        i = seq.index("assigned")
        assert seq[i : i + 6] == ["assigned", "approach", "grasp", "sealed", "detached", "harvested"]
    assert all(0 < r["cycle_s"] < 10 and r["approach_rms_px"] < 5 for r in done)
    # where the eye-in-hand camera saw each fruit is within a cup's reach of the truth, and so are the fixed camera's
    # estimates once the seals corrected them
    for r in done:
        seen, true = (np.array([r[f"{p}{c}_m"] for c in "xyz"]) for p in ("seen_", "true_"))
        assert np.linalg.norm(seen - true) < 0.05 and r["apple"] >= 0
    assert m["fixed_camera_error_m_median"] < 0.05


def test_an_uncalibrated_arm_finds_its_fruit_and_the_fixed_camera_is_corrected_by_the_seals():
    """The default belief (the tracking experiments' errors): the fixed camera puts fruit tens of cm off, the arms find
    them (from the view pose or the search) and every seal corrects the estimates; one stop."""
    res = run({"stops": 1, "max_duration": 45.0})
    m = res.metrics
    assert m["apples_harvested"] >= 3 and m["dropped_outside_bin"] == 0
    # the estimates, corrected by what was learnt (one stop: the median offset of a few seals), against where the apples
    # hung: below the smallest raw error of this draw (0.23-0.52 m, seed 0; 1.5 cm once a whole row has taught it)
    assert m["fixed_camera_error_m_median"] < 0.2


def test_an_apple_released_as_the_episode_ends_is_counted_once_it_lands():
    t_h = min(e[0] for e in run(SHORT).events if e[3] == "harvested")  # the first release's end
    release_s = HarvestConfig().pick.release_s
    res = run(SHORT | {"max_duration": round(t_h - release_s + 0.05, 3)})  # 50 ms after the vacuum went off
    m = res.metrics
    assert m["dropped_outside_bin"] == 0 and m["apples_harvested"] >= 1  # it fell into the bin


def test_stems_that_never_release_are_skipped_and_the_episode_ends():
    res = run(SHORT | {"max_duration": 30.0, "scene.detach_force": 5000.0, "scene.suction_force": 5000.0})
    m = res.metrics
    assert m["apples_harvested"] == 0 and m["failures"].get("stem_will_not_release", 0) >= 2
    assert m["finished"] and m["episode_sim_s"] < 30.0  # it did not hang on them


def test_a_seal_weaker_than_the_stem_is_a_logged_failure():
    res = run(SHORT | {"max_duration": 12.0, "scene.detach_force": 5000.0, "scene.suction_force": 15.0})
    assert res.metrics["apples_harvested"] == 0 and res.metrics["failures"].get("seal_lost", 0) >= 2
    assert res.metrics["seal_losses"] >= 2


def test_bad_harvest_configs_are_one_line_errors():
    with pytest.raises(ConfigError, match=r"unknown key 'pick\.retrys'"):
        _cfg({"pick.retrys": 2})
    with pytest.raises(ConfigError, match="suction_cup"):
        _cfg({"scene.end_effector": "none"})
    with pytest.raises(ConfigError, match=r"gains\.dt / substeps"):
        _cfg({"substeps": 2})


def test_harvest_cli_run_directory_and_resume(tmp_path, capsys):
    out = tmp_path / "h"
    args = ["harvest", "--out", str(out), "--quiet", "--set", "stops=1", "--set", "max_duration=3.0"]
    assert main(args) == 0
    for name in ("config.json", "config.toml", "trajectory.npz", "events.csv", "timeline.csv", "collisions.csv",
                 "metrics.json", "figures/harvest_timeline.png"):  # fmt: skip
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    assert m["episode_sim_s"] == pytest.approx(3.0, abs=0.01)
    rows = list(csv.DictReader((out / "timeline.csv").open()))
    assert rows and rows[0]["event"] == "assigned"
    mtime = (out / "metrics.json").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 0  # the same finished episode: skipped
    assert "already holds" in capsys.readouterr().out and (out / "metrics.json").stat().st_mtime_ns == mtime
    replay = ["harvest", str(out / "config.toml"), "--out", str(tmp_path / "r"), "--quiet"]
    assert main(replay) == 0
    a = np.load(out / "trajectory.npz")
    b = np.load(tmp_path / "r" / "trajectory.npz")
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)  # config.toml replays it exactly
    assert main(["harvest", "--out", str(tmp_path / "x"), "--set", "pick.view_distanse=0.4"]) == 2
    assert "did you mean 'pick.view_distance'" in capsys.readouterr().err


def test_a_harvest_sweep_runs_episodes_into_trial_directories_and_resumes(tmp_path, capsys):
    cfg = tmp_path / "h.toml"
    cfg.write_text("stops = 1\nmax_duration = 2.0\n[pick]\nretries = 1\n")
    out = tmp_path / "sw"
    args = ["sweep", str(cfg), "--out", str(out), "--grid", "seed=0,1", "--quiet"]
    assert main(args) == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["seed"] for r in rows] == ["0", "1"] and all(r["success_rate"] != "" for r in rows)
    trials = sorted((out / "trials").iterdir())
    assert len(trials) == 2 and all((t / "events.csv").is_file() and (t / "metrics.json").is_file() for t in trials)
    assert json.loads((trials[1] / "config.json").read_text())["harvest"]["seed"] == 1
    (row,) = json.loads((out / "summary.json").read_text())  # the study's summary: one condition, both seeds
    ms = [json.loads((t / "metrics.json").read_text()) for t in trials]
    assert row["condition"] == "base" and row["episodes"] == 2
    assert row["apples_harvested"] == sum(m["apples_harvested"] for m in ms)
    assert (out / "summary.md").read_text().count("\n") == 3 and (out / "figures" / "harvest_summary.png").is_file()
    stamps = [(t / "metrics.json").stat().st_mtime_ns for t in trials]
    assert main(args) == 0  # finished trials are not run again
    assert [(t / "metrics.json").stat().st_mtime_ns for t in trials] == stamps
    capsys.readouterr()
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "bad"), "--grid", "pick.retrys=1"]) == 2
    assert "pick.retrys" in capsys.readouterr().err


# -- every harvest key reaches the episode ---------------------------------------------------------------
CHANGES: dict[str, dict[str, Any]] = {
    "controller": {"controller": "reference"},
    "seed": {"seed": 1},
    "stops": {"stops": 2},
    "stop_spacing": {"stop_spacing": 0.8},
    "base_move_s": {"base_move_s": 2.0},
    "settle_s": {"settle_s": 0.2},
    "window_m": {"window_m": 0.3},
    "search_depth_m": {"search_depth_m": 1.0},
    "max_duration": {"max_duration": 2.5},
    "substeps": {"substeps": 2, "scene.timestep": 1e-3},
    "log_every": {"log_every": 7},
    "pick.view_distance": {"pick.view_distance": 0.45},
    "pick.search_distance": {"pick.search_distance": 0.0},
    "pick.joint_speed": {"pick.joint_speed": 1.5},
    "pick.approach_s": {"pick.approach_s": 2.5},
    "pick.spiral_radius_px": {"pick.spiral_radius_px": 5.0},
    "pick.spiral_period_s": {"pick.spiral_period_s": 1.0},
    "pick.approach_depth_mm": {"pick.approach_depth_mm": 340.0},
    "pick.approach_tol_px": {"pick.approach_tol_px": 0.01},
    "pick.approach_settle_s": {"pick.approach_settle_s": 0.5},
    "pick.lost_s": {"pick.lost_s": 0.1},
    "pick.grasp_speed": {"pick.grasp_speed": 0.2},
    "pick.grasp_overshoot": {"pick.grasp_overshoot": 0.0},
    "pick.pull_distance": {"pick.pull_distance": 0.08},
    "pick.pull_s": {"pick.pull_s": 0.5},
    "pick.pull_tol": {"pick.pull_tol": 1e-4},
    "pick.release_s": {"pick.release_s": 0.6},
    "pick.retreat_distance": {"pick.retreat_distance": 0.0},
    "pick.retries": {"pick.retries": 0},
    "pick.apple_budget_s": {"pick.apple_budget_s": 3.0},
    "pick.min_separation": {"pick.min_separation": 2.0},
    "learn_offsets": {"learn_offsets": False},
    "pick.fruit_radius": {"pick.fruit_radius": 0.06},
    "pick.place_height": {"pick.place_height": 0.4},
    "pick.drop_spots": {"pick.drop_spots": 1},
    "wind.preset": {"wind.preset": "breeze"},
    "wind.mean_speed": {"wind.mean_speed": 4.0},
    "wind.gust_intensity": {"wind.gust_intensity": 0.2},
    "wind.gust_hz": {"wind.gust_hz": 0.8},
    "wind.direction_deg": {"wind.direction_deg": 60.0},
    "wind.direction_sway_deg": {"wind.direction_sway_deg": 10.0},
    "wind.twig_hz": {"wind.twig_hz": [0.4, 0.9]},
    "wind.compliance": {"wind.compliance": 0.002},
    "odometry.scale_drift": {"odometry.scale_drift": 0.03},
    "odometry.yaw_drift_deg_per_m": {"odometry.yaw_drift_deg_per_m": 2.0},
}
"""A value other than the default for each harvest-only key (all valid together)."""
SHARED_TABLES = ("sensor.", "estimator.", "gains.", "uncertainty.", "scene.")
"""The run's own dataclasses, reaching the same constructors (checked leaf by leaf in test_config_knobs.py); here
their wiring into the episode is checked."""
READ_IN = {
    "pick.": ("harvest/agent.py", "harvest/planner.py", "trials/harvest.py"),
    "odometry.": ("sim/odometry.py",),
    "wind.": ("sim/wind.py",),
    "": ("trials/harvest.py",),
}
"""Where the harvest's keys act: the phase machine, the planner and the episode."""


def _source_without_config_classes(rel: str) -> str:
    """A module's source with the config dataclasses' bodies cut out (where a key is declared, not read)."""
    import re
    from pathlib import Path

    import harvestvs

    text = (Path(harvestvs.__file__).parent / rel).read_text()
    return re.sub(r"class (HarvestConfig|PickConfig|OdometryConfig|WindConfig)\b.*?\n(?=\S)", "", text, flags=re.S)


def test_a_harvest_study_on_ray_gives_the_process_pools_results_and_summary(tmp_path):
    pytest.importorskip("ray")
    cfg = tmp_path / "h.toml"
    cfg.write_text(
        "stops = 1\nmax_duration = 9.0\n[uncertainty]\nintrinsics = 0.05\nrotation_deg = 3.0\ntranslation_m = 0.02\n"
    )
    out = {}
    for backend in ("local", "ray"):
        out[backend] = tmp_path / backend
        grid = ["--grid", "controller=hybrid,reference"]
        assert main(["sweep", str(cfg), "--out", str(out[backend]), *grid, "--backend", backend, "--quiet"]) == 0
    wall = {"wall_time_s", "realtime_factor"}
    rows = {b: [{k: v for k, v in r.items() if k not in wall} for r in csv.DictReader((o / "results.csv").open())]
            for b, o in out.items()}  # fmt: skip
    assert len(rows["local"]) == 2 and rows["local"] == rows["ray"]
    assert sum(int(r["apples_harvested"]) for r in rows["local"]) > 0  # the episodes harvested something
    summaries = {b: json.loads((o / "summary.json").read_text()) for b, o in out.items()}
    assert summaries["local"] == summaries["ray"] and [r["condition"] for r in summaries["local"]] == [
        "controller=hybrid",
        "controller=reference",
    ]


def test_every_harvest_leaf_is_listed():
    keys = {leaf.key for leaf in leaves(HarvestConfig) if not leaf.key.startswith(SHARED_TABLES)}
    assert keys == set(CHANGES), "say in CHANGES what a new harvest key is changed to"


@pytest.mark.parametrize("key", sorted(CHANGES))
def test_every_harvest_leaf_is_read_where_it_acts(key):
    """A key declared but read nowhere is the silently dropped knob: its name must be read (``.name``) in the code
    that acts on it, outside the dataclass that declares it."""
    import re

    prefix = next((p for p in ("pick.", "odometry.", "wind.") if key.startswith(p)), "")
    name = key.removeprefix(prefix)
    text = "".join(_source_without_config_classes(rel) for rel in READ_IN[prefix])
    read = rf"\.{name}\b|value\(\"{name}\"\)"  # an attribute, or the wind's preset-or-key lookup
    assert re.search(read, text), f"{key} is declared but not read in {READ_IN[prefix]}"


def test_the_episode_is_built_from_every_harvest_key():
    """One episode with every harvest-only key changed: each built piece holds the changed value (the phase
    machines the pick table, the planner its separation, the drop poses their count and height, the physics its
    substep), and the pieces computed at build time differ from the default episode's."""
    changed: dict[str, Any] = {}
    for c in CHANGES.values():
        changed |= c
    cfg = _cfg(SHORT | changed)
    base, ep = HarvestEpisode(_cfg(SHORT)), HarvestEpisode(cfg)
    try:
        assert ep.cfg == cfg and ep.planner.min_separation == cfg.pick.min_separation == 2.0
        assert ep.orchard.model.opt.timestep == pytest.approx(1e-3)  # gains.dt / substeps
        for k, rig in enumerate(ep.arms):
            agent, ref = rig.agent, base.arms[k].agent
            assert agent.cfg is cfg.pick and agent.ctrl.kind == "reference" and ref.ctrl.kind == "hybrid"
            assert len(agent.drops) == 1 < len(ref.drops)  # pick.drop_spots
            assert not np.allclose(agent.q_place, ref.q_place)  # pick.place_height
        assert abs(ep.odometry.scale) == 0.03 and abs(ep.odometry.yaw_rate) == pytest.approx(np.deg2rad(2.0))
        w = ep.wind  # every part of the wind reaches the twigs' model
        assert (w.U, w.intensity, w.c) == (4.0, 0.2, 0.002) and not w.cfg.still
        assert np.all((w.w >= 2 * np.pi * 0.4 - 1e-9) & (w.w <= 2 * np.pi * 0.9 + 1e-9))
        assert w._a_g == pytest.approx(np.exp(-2 * np.pi * 0.8 * cfg.gains.dt))
        assert w.cfg.value("direction_deg") == 60.0 and w.cfg.value("direction_sway_deg") == 10.0
        for key, c in CHANGES.items():
            node: Any = ep.cfg
            for part in key.split("."):
                node = getattr(node, part)
            assert node == pytest.approx(c[key]), key
    finally:
        for e in (base, ep):
            e.close()


def test_shared_tables_are_wired_into_the_episode():
    cfg = _cfg(SHORT | {"sensor.pixel_noise": 0.3, "gains.lam": 2.5, "estimator.fruit_accel": 0.05,
                        "scene.detach_force": 25.0})  # fmt: skip
    ep = HarvestEpisode(cfg)
    try:
        assert ep.orchard.config.detach_force == 25.0
        for rig in ep.arms:
            # the gains as given; the sensor's camera description for the identification and the estimator
            assert rig.agent.ctrl.cfg == cfg.gains
            assert rig.agent.ctrl.camera == cfg.sensor.camera and rig.agent.ctrl.camera.pixel_sigma == 0.3
            assert rig.sensor.cfg is cfg.sensor
            assert rig.agent.new_estimator().cfg is cfg.estimator  # type: ignore[attr-defined]
            assert rig.agent.new_estimator().completion is not None  # type: ignore[attr-defined]  # harvest default
    finally:
        ep.close()
    a = HarvestEpisode(_cfg(SHORT))
    b = HarvestEpisode(_cfg(SHORT | {f"uncertainty.{k}": 0.0 for k in ("intrinsics", "rotation_deg", "translation_m")}))
    try:
        assert not np.allclose(a.arms[0].calibration.fixed.K, b.arms[0].calibration.fixed.K)
        true = b.orchard.camera("fixed_cam").model.intrinsics.K
        np.testing.assert_allclose(b.arms[0].calibration.fixed.K, true)
    finally:
        a.close()
        b.close()
    assert HarvestConfig().uncertainty == Uncertainty()  # the harvest starts uncalibrated, as the tracking experiments


def test_harvest_video(tmp_path):
    import imageio.v2 as imageio

    res = run_harvest(_cfg({"stops": 1, "max_duration": 0.6}), video=tmp_path / "h.mp4", video_fps=5.0)
    assert res.metrics["episode_sim_s"] == pytest.approx(0.6, abs=0.01)
    reader = imageio.get_reader(str(tmp_path / "h.mp4"))
    try:
        assert reader.count_frames() == 4  # t = 0, 0.2, 0.4, 0.6 s
        frame = reader.get_data(0)
    finally:
        reader.close()
    assert frame.shape[0] >= 480 and frame.shape[1] > 960  # the chase camera beside the arms' views


@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_drop_points_spread_over_the_arms_half_of_the_bin(n):
    from harvestvs.sim.scene import BinInfo
    from harvestvs.trials.harvest import DROP_X_INNER, drop_points

    b, r = BinInfo(), 0.04
    for side in (-1.0, 1.0):
        pts = np.array(drop_points(b, side, n, r))
        assert pts.shape == (n, 2) and len({tuple(p) for p in pts}) == n  # distinct
        assert np.all(np.sign(pts[:, 0]) == side) and np.all(abs(pts[:, 0]) >= DROP_X_INNER - 1e-12)
        for x, y in pts:  # a fruit of radius r dropped there is inside the walls
            assert b.contains(np.array([x, y, b.centre[2] + r]), margin=r)
        if n >= 4:  # the first pass (zig-zag over both rows) puts fruit a diameter apart along the whole half
            first = pts[: -(-n // 2)]
            d = np.linalg.norm(first[:, None] - first[None], axis=-1) + np.eye(len(first))
            assert d.min() >= 2 * r - 1e-9 and np.ptp(pts[:, 0]) > 0.2 and len(set(first[:, 1])) == 2


def test_each_arm_drops_its_fruit_at_its_points_in_turn():
    from harvestvs.harvest.reach import flange_pose

    ep = HarvestEpisode(_cfg({"pick.drop_spots": 4}))
    try:
        for rig in ep.arms:
            a = rig.agent
            assert a.drops.shape == (4, 6) and not np.allclose(a.drops[0], a.q_place)
            xs = [flange_pose(q)[:3, 3] for q in a.drops]  # in the arm's base frame: distinct, at one height
            assert min(np.linalg.norm(p - q) for i, p in enumerate(xs) for q in xs[i + 1 :]) > 0.07
            assert np.ptp([p[2] for p in xs]) < 1e-6
    finally:
        ep.close()


def test_the_harvest_summary_pools_episodes_per_condition():
    from harvestvs.studies.harvest_summary import markdown, summarize

    def m(reach, got, cycle, fail, seed):
        return {"apples_in_row": 40, "apples_in_reach": reach + 5, "apples_attempted": reach, "apples_harvested": got,
                "success_rate": got / reach, "cycle_time_s_mean": cycle, "failures": fail, "collisions_total": seed,
                "dropped_outside_bin": 0}  # fmt: skip

    rows = summarize([
        ({"seed": 0, "wind.preset": "calm"}, m(30, 29, 7.0, {"not_in_view": 1}, 0)),
        ({"seed": 1, "wind.preset": "calm"}, m(20, 20, 8.0, {}, 1)),
        ({"seed": 0, "wind.preset": "gusty"}, m(25, 20, 9.0, {"lost_from_view": 3, "not_in_view": 2}, 0)),
    ])  # fmt: skip
    calm, gusty = rows
    assert calm["condition"] == "wind.preset=calm" and calm["episodes"] == 2 and calm["apples_in_row"] == 80
    assert calm["success_of_attempted"] == pytest.approx(49 / 50) and calm["success_min"] == pytest.approx(29 / 30)
    assert calm["apples_in_reach"] == 60 and calm["success_of_in_reach"] == pytest.approx(49 / 60)
    assert calm["episode_success_of_in_reach"] == pytest.approx([29 / 35, 20 / 25])
    assert calm["cycle_time_s_mean"] == pytest.approx(7.5) and calm["cycle_time_s_std"] == pytest.approx(0.5)
    assert calm["failures"] == {"not_in_view": 1} and calm["collisions_total"] == 1
    assert gusty["failures"] == {"lost_from_view": 3, "not_in_view": 2} and gusty["cycle_time_s_std"] is None
    table = markdown(rows)
    assert "98 %" in table and "lost_from_view 3, not_in_view 2" in table


def test_a_harvest_study_is_written_with_its_figures_and_reported_on_its_own_page(tmp_path):
    from harvestvs.studies import harvest_summary, report

    def m(reach, got):
        return {"apples_in_row": 40, "apples_in_reach": reach + 5, "apples_attempted": reach, "apples_harvested": got,
                "cycle_time_s_mean": 7.0, "failures": {}, "collisions_total": 0, "dropped_outside_bin": 0,
                "wall_time_s": 30.0}  # fmt: skip

    trials = [
        ({"seed": s, "controller": c, "wind.preset": w}, m(30, 30 - k - s))
        for k, w in enumerate(("calm", "breeze", "gusty")) for c in ("hybrid", "look_and_move") for s in (0, 1)
    ]  # fmt: skip
    out = tmp_path / "runs" / "harvest_wind"
    rows = harvest_summary.write(out, trials, planned=len(trials) + 2)
    assert len(rows) == 6 and (out / "figures" / "success_vs_wind.png").stat().st_size > 1000
    stamp = json.loads((out / "provenance.json").read_text())
    assert stamp["runs_finished"] == 12 and stamp["runs_planned"] == 14 and stamp["episode_wall_s"] == 360.0
    assert harvest_summary.wind_figure([{"condition": "controller=hybrid"}], tmp_path / "x.png") is None  # no wind axis
    manifest = tmp_path / "m.toml"
    manifest.write_text(
        f'page = "{tmp_path / "docs" / "h.md"}"\nruns = "{tmp_path / "runs"}"\nreadme = "{tmp_path / "R.md"}"\n'
        '[[study]]\nname = "harvest_wind"\ntitle = "wind"\nargs = ["sweep", "configs/harvest_row.toml"]\n'
        'headline = "wind.preset=breeze"\n'
    )
    (tmp_path / "R.md").write_text(f"# x\n{report.HARVEST_START}\nold\n{report.HARVEST_END}\n")
    page, n = report.write_page(report.load_manifest(manifest))
    text = page.read_text()
    assert n == 1 and text.startswith("# Harvest results") and "12 of 14 runs (partial)" in text
    assert "success of in reach" in text and "(figures/harvest_wind_success_vs_wind.png)" in text
    assert (tmp_path / "docs" / "figures" / "harvest_wind_success_vs_wind.png").is_file()
    readme = (tmp_path / "R.md").read_text()
    assert "old" not in readme and "| breeze (wind.preset), 2 seeds | 95 % · 81 % · 7.0 s |" in readme


def test_apples_in_reach_are_the_ones_an_arm_could_pick_from_a_stop():
    wide, narrow = HarvestEpisode(_cfg({"stops": 2})), HarvestEpisode(_cfg({"stops": 2, "window_m": 0.2}))
    try:
        x0 = float(wide._T_world_mobile()[0, 3])
        assert 0 < len(wide.in_reach) < len(wide.orchard.apples)
        assert set(narrow.in_reach) < set(wide.in_reach)
        for i in range(len(wide.orchard.apples)):
            p = wide._apple_p0[i]
            gaps = [p[0] - (x0 + s * wide.cfg.stop_spacing) for s in range(2)]
            reachable = False
            for s, gap in enumerate(gaps):  # in some stop's window, and in reach of the arm whose half it is in
                if abs(gap) <= wide.cfg.window_m:
                    k = int(gap >= 0)
                    T = np.linalg.inv(wide.orchard.T_world_base(wide.data, k))
                    q = p - np.array([s * wide.cfg.stop_spacing, 0.0, 0.0])
                    reachable = reachable or wide.arms[k].agent.can_reach(T[:3, :3] @ q + T[:3, 3])
            assert (i in wide.in_reach) == reachable
    finally:
        for ep in (wide, narrow):
            ep.close()
    m = run(SHORT).metrics
    assert m["apples_in_reach"] > 0
    assert m["success_of_in_reach"] == pytest.approx(m["apples_harvested"] / m["apples_in_reach"])
    assert m["success_of_in_reach"] <= 1.0  # an apple in the bin was in reach, whatever the geometric test said


def test_the_oracle_harvests_with_the_true_cameras_held() -> None:
    from harvestvs.trials.closed_loop import true_cameras

    ep = HarvestEpisode(_cfg(SHORT | {"controller": "oracle"}))
    try:
        for k, rig in enumerate(ep.arms):
            eih, fixed = true_cameras(ep.orchard, ep.data, k)
            assert rig.calibration.eih.intrinsics == eih.intrinsics
            np.testing.assert_allclose(rig.calibration.fixed.T_parent_cam, fixed.T_parent_cam)
            assert not rig.agent.ctrl.adapt and not rig.agent.look_and_move
    finally:
        ep.close()
    with pytest.raises(ValueError, match="'look_and_move', 'oracle'"):
        _cfg({"controller": "calibrated"})


def test_look_and_move_grasps_from_the_fixed_cameras_estimate_without_an_image():
    from harvestvs.harvest.agent import LOOK_AND_MOVE_STANDOFF_M, STRAIGHT
    from harvestvs.harvest.reach import flange_pose

    res = run(SHORT | {"controller": "look_and_move"})
    kinds = {e[3] for e in res.events}
    assert "approach" not in kinds and "grasp" in kinds  # no visual servo, a blind grasp from the pre-grasp pose
    assert res.metrics["approach_rms_px_mean"] is None and res.metrics["eye_in_hand_error_m_median"] is None
    assert res.metrics["apples_attempted"] > 0
    ep = HarvestEpisode(_cfg(SHORT | {"controller": "look_and_move"}))
    try:
        agent = ep.arms[1].agent
        assert agent.look_and_move and not ep.arms[0].agent.ctrl.adapt
        p_b = np.array([0.1, 0.75, 0.25])  # a fruit in front of the arm [m, base frame]
        (q_pre, *_) = agent._views(p_b)
        T = flange_pose(q_pre) @ agent.tool.T_flange_lip
        front = p_b - agent.cfg.fruit_radius * STRAIGHT
        np.testing.assert_allclose(T[:3, 3], front - LOOK_AND_MOVE_STANDOFF_M * STRAIGHT, atol=2e-3)
        np.testing.assert_allclose(T[:3, 2], STRAIGHT, atol=2e-3)  # the cup's axis along the approach
    finally:
        ep.close()


def test_the_cameras_are_handed_the_targets_neighbours_with_its_hint():
    """``_hints``: the target's predicted image points, and those of every fruit still on the tree within
    ``NEIGHBOUR_M`` of it, through the same believed cameras (the acquisition's constellation)."""
    from harvestvs.harvest.agent import Target
    from harvestvs.trials.harvest import NEIGHBOUR_M

    ep = HarvestEpisode(_cfg(SHORT))
    try:
        ep._search(0.0)
        fruits = ep.planner.fruits
        P = np.array([ep.planner.estimate(f) for f in fruits])
        near = (np.linalg.norm(P[:, None] - P[None], axis=-1) <= NEIGHBOUR_M).sum(axis=1) - 1
        i = int(np.argmax(near))
        assert near[i] >= 2
        rig = ep.arms[1]
        rig.agent.target = Target(fruits[i].id, ep._p_base(1, P[i]))
        (_, fixed), (around_eih, around_fixed) = ep._hints(rig)  # from home the eye-in-hand camera sees no fruit
        assert fixed is not None
        assert len(around_fixed) == near[i] and len(around_eih) <= near[i]  # the fixed camera sees them all
        # a neighbour's prediction is where the same projection puts its estimate
        j = next(k for k in range(len(fruits)) if k != i and np.linalg.norm(P[k] - P[i]) <= NEIGHBOUR_M)
        rig.agent.target = Target(fruits[j].id, ep._p_base(1, P[j]))
        (_, fixed_j), _ = ep._hints(rig)
        assert any(np.hypot(u - fixed_j[0], v - fixed_j[1]) < 1e-9 for u, v in around_fixed)
        fruits[j].status = "harvested"  # a fruit in the bin is no neighbour
        rig.agent.target = Target(fruits[i].id, ep._p_base(1, P[i]))
        assert len(ep._hints(rig)[1][1]) == near[i] - 1
    finally:
        ep.close()
