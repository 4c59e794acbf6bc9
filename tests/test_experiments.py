"""Configs, run directories, figures from saved data, reproduce, resumable sweeps, the Ray backend."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from harvestvs import cli
from harvestvs.batches import batch, rundir
from harvestvs.config import ConfigError, apply_overrides, dump_toml, from_dict, read_toml, to_dict
from harvestvs.studies.sweep import SweepSpec, run_sweep
from harvestvs.trials import closed_loop
from harvestvs.trials.closed_loop import RunConfig

ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "duration": 1.2,
    "steady_from": 0.5,
    "scene": {"apples_per_tree": 1, "n_trees": 1},
    "spiral": {"approach_s": 1.0},
}


def test_shipped_configs_load():
    from harvestvs.trials.harvest import HarvestConfig

    for path in sorted((ROOT / "configs").glob("*.toml")):
        data = read_toml(path)
        if path.name.startswith("harvest_"):
            assert isinstance(from_dict(HarvestConfig, data, str(path)), HarvestConfig)
            continue
        data.pop("reproduce", None)
        data.pop("sweep", None)
        cfg = from_dict(RunConfig, data, str(path))
        assert isinstance(cfg, RunConfig)
    assert from_dict(RunConfig, read_toml(ROOT / "configs/paper_rectangle.toml")).motion.kind == "rectangle"


def test_config_roundtrip_and_overrides():
    cfg = RunConfig()
    import tomllib

    assert from_dict(RunConfig, tomllib.loads(dump_toml(to_dict(cfg)))) == cfg
    data = apply_overrides({}, ["gains.K2=[20,20,20,3,3,3]", "motion.kind=rectangle", "seed=4"])
    c2 = from_dict(RunConfig, data)
    assert c2.gains.K2 == (20.0, 20.0, 20.0, 3.0, 3.0, 3.0) and c2.motion.kind == "rectangle" and c2.seed == 4


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"gains": {"lamda": 3}}, r"x\.toml: unknown key 'gains\.lamda' \(did you mean 'gains\.lam'\?\)"),
        ({"duration": "long"}, r"x\.toml: 'duration' must be a number"),
        ({"seed": 1.5}, r"'seed' must be an integer"),
        ({"motion": {"kind": "zigzag"}}, r"'motion\.kind' must be one of"),
        ({"scene": {"apples_per_tree": -2}}, r"x\.toml: 'scene\.apples_per_tree' must be in \[0, 50\], got -2"),
        ({"sensor": {"dropout": 2.0}}, r"x\.toml: 'sensor\.dropout' must be in \[0, 1\), got 2\.0"),
        ({"gains": {"K2": [1.0, 2.0]}}, r"K2"),
    ],
)
def test_config_errors_name_the_key_and_file(data, match):
    with pytest.raises(ConfigError, match=match):
        from_dict(RunConfig, data, "x.toml")


def test_cli_config_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 5\n[gains]\nlamda = 3\n")
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.toml" in err and "gains.lamda" in err
    assert cli.main(["run", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "r")]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "broken.toml").write_text("duration = = 3\n")
    assert cli.main(["run", str(tmp_path / "broken.toml"), "--out", str(tmp_path / "r")]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert cli.main(["plot", str(tmp_path)]) == 2
    assert not (tmp_path / "r" / "metrics.json").exists()


def _tiny_toml(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(
        "duration = 1.2\nsteady_from = 0.5\n[spiral]\napproach_s = 1.0\n[scene]\napples_per_tree = 1\nn_trees = 1\n"
        + extra
    )
    return p


@pytest.mark.slow
def test_run_writes_a_complete_run_directory_and_plot_redraws_without_simulating(tmp_path, monkeypatch, capsys):
    cfg = _tiny_toml(tmp_path)
    out = tmp_path / "run"
    assert cli.main(["run", str(cfg), "--set", "seed=3", "--out", str(out), "--quiet"]) == 0
    meta = json.loads((out / "config.json").read_text())
    assert meta["meta"]["seed"] == 3 and meta["run"]["scene"]["n_trees"] == 1 and meta["meta"]["harvestvs_version"]
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("steady_rms_px", "steady_max_px", "steady_rms_depth_mm", "convergence_time_s", "final_error_px",
                "final_error_mm", "peak_torque_nm", "saturation_fraction", "max_cond_Q", "stable", "sim_time_s", "wall_time_s"):  # fmt: skip
        assert key in metrics
    with np.load(out / "trajectory.npz") as z:
        assert {"t", "y", "y_d", "tau", "cond_Q"} <= set(z.files)
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "image_trajectories.png" in figs and "torques.png" in figs
    for p in (out / "figures").glob("*.png"):
        p.unlink()

    def no_sim(*a, **k):
        raise AssertionError("plot must not re-simulate")

    monkeypatch.setattr(closed_loop, "run_closed_loop", no_sim)
    assert cli.main(["plot", str(out)]) == 0
    redrawn = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert redrawn == figs
    assert all((out / "figures" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in redrawn)


@pytest.mark.slow
def test_reproduce_tiny_gives_a_complete_summary(tmp_path):
    cfg = _tiny_toml(tmp_path, "[reproduce]\nseeds = 1\nworkers = 1\n")
    out = tmp_path / "rep"
    assert cli.main(["reproduce", str(cfg), "--out", str(out), "--quiet"]) == 0
    rows = json.loads((out / "summary.json").read_text())
    assert {(r["motion"], r["controller"]) for r in rows} == {
        (m, c) for m in ("circle", "rectangle") for c in ("hybrid", "paper", "reference", "oracle")
    }  # the default: the project's hybrid, the paper's method as published, the reference and the oracle
    for r in rows:
        assert set(r) >= {"motion", "controller", "seeds", "steady_rms_px_mean", "steady_rms_px_max", "steady_rms_depth_mm_mean",
                          "convergence_time_s_mean", "saturation_fraction_max", "stable_runs"}  # fmt: skip
        assert r["seeds"] == 1 and r["steady_rms_px_mean"] is not None
    md = (out / "summary.md").read_text()
    assert md.count("\n") == 2 + len(rows) and "steady_rms_px_mean" in md
    for motion in ("circle", "rectangle"):
        assert (out / "figures" / f"{motion}_trajectories.png").is_file()
        assert (out / "figures" / f"{motion}_feature1_error.png").is_file()
        assert (out / "figures" / f"{motion}_torques_proposed.png").is_file()


def _base() -> dict:
    return json.loads(json.dumps(TINY))


@pytest.mark.slow
def test_sweep_killed_midway_resumes_without_lost_or_repeated_trials(tmp_path, monkeypatch):
    spec = SweepSpec(grid={"seed": [0, 1, 2], "gains.lam": [3.0]})
    real = closed_loop.run_closed_loop
    calls: list[int] = []

    def crashing(cfg, *a, **k):
        calls.append(cfg.seed)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the sweep is killed during its second trial
        return real(cfg, *a, **k)

    monkeypatch.setattr(batch, "run_closed_loop", crashing)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(_base(), spec, tmp_path / "sw", workers=1)
    done = sorted(p.parent.name for p in (tmp_path / "sw" / "trials").glob("*/metrics.json"))
    assert len(done) == 1
    with open(tmp_path / "sw" / "results.csv") as fh:  # the partial table of what finished
        assert [r["name"] for r in csv.DictReader(fh)] == done
    calls.clear()

    def counting(cfg, *a, **k):
        calls.append(cfg.seed)
        return real(cfg, *a, **k)

    monkeypatch.setattr(batch, "run_closed_loop", counting)
    rows = run_sweep(_base(), spec, tmp_path / "sw", workers=1)
    assert sorted(calls) == [1, 2]  # only the unfinished trials ran again
    assert sorted(r["seed"] for r in rows) == [0, 1, 2]
    with open(tmp_path / "sw" / "results.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 3 and len({r["name"] for r in table}) == 3
    calls.clear()
    run_sweep(_base(), spec, tmp_path / "sw", workers=1)
    assert calls == []  # a finished sweep runs nothing


def test_random_sweep_is_seeded_and_in_range():
    spec = SweepSpec(random={"uncertainty.intrinsics": (0.05, 0.3), "seed": (0, 9)}, n=6, seed=4)
    a, b = spec.trials(), spec.trials()
    assert [t.overrides for t in a] == [t.overrides for t in b]
    for t in a:
        assert 0.05 <= t.overrides["uncertainty.intrinsics"] <= 0.3 and isinstance(t.overrides["seed"], int)
    with pytest.raises(ConfigError, match="grid or random"):
        SweepSpec().trials()


@pytest.mark.slow
def test_ray_backend_gives_the_same_table_as_local(tmp_path):
    pytest.importorskip("ray")
    spec = SweepSpec(grid={"seed": [0, 1]})
    local = run_sweep(_base(), spec, tmp_path / "local", workers=1)
    remote = run_sweep(_base(), spec, tmp_path / "ray", backend="ray")
    drop = {"wall_time_s"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in local] == [
        {k: v for k, v in r.items() if k not in drop} for r in remote
    ]


def test_view_says_clearly_when_there_is_no_display(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["view", "--duration", "1", "--set", "steady_from=0.5"]) == 3
    err = capsys.readouterr().err
    assert "needs a display" in err and "--video" in err


@pytest.mark.slow
def test_one_at_a_time_sweep_trials_and_the_robustness_figure(tmp_path, capsys):
    spec = SweepSpec(grid={"controller": ["hybrid", "reference"], "seed": [0, 1]},
                     oat={"sensor.pixel_noise": [0.0, 0.5], "sensor.latency_frames": [0, 1, 2]})  # fmt: skip
    trials = spec.trials()
    assert len(trials) == (2 + 3) * 4 and len({json.dumps(t.overrides, sort_keys=True) for t in trials}) == 20
    assert all(len(t.overrides) == 3 for t in trials)  # one varied key + the crossing, nothing else
    # the figure is drawn from results.csv only
    out = tmp_path / "sw"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"oat": spec.oat, "grid": spec.grid, "trials": []}))
    rows = [dict(t.overrides, steady_rms_px=1.0 + i, stable=i % 3 != 0) for i, t in enumerate(trials)]
    from harvestvs.studies.sweep import write_table

    write_table(rows, out)
    assert cli.main(["plot", str(out)]) == 0
    assert (out / "figures" / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ConfigError, match="both in the grid and one-at-a-time"):
        SweepSpec(grid={"seed": [0]}, oat={"seed": [1]})


def test_a_nested_table_keeps_its_parents_defaults():
    """``--set scene.seed=5`` changes the seed of the run's scene (2 apples per tree), not of SceneConfig()'s
    (5); a harvest's ``[scene]`` with one key is still the harvest's row."""
    from harvestvs.trials.harvest import HarvestConfig, harvest_scene

    run = from_dict(RunConfig, apply_overrides({}, ["scene.seed=5"]))
    assert run.scene.seed == 5 and run.scene.apples_per_tree == RunConfig().scene.apples_per_tree == 2
    h = from_dict(HarvestConfig, apply_overrides({}, ["scene.detach_force=30", "gains.lam=2.5"]))
    assert h.scene.detach_force == 30.0 and h.scene.n_trees == harvest_scene().n_trees
    assert h.gains.lam == 2.5 and h.gains.K1 == HarvestConfig().gains.K1


def _stand_in(job, out):
    """A stand-in run for the batch's failure channel: job "b" raises deep inside, the others finish."""
    if job.name == "b":
        raise ValueError("the eye-in-hand camera does not see the target's three markers at the start")
    rundir.write_json(out / "metrics.json", {"job": job.name})
    return {"job": job.name}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_run_does_not_stop_the_batch_and_says_why(tmp_path, monkeypatch, workers):
    monkeypatch.setattr(batch, "_execute", _stand_in)  # forked pool workers inherit it
    jobs = [batch.Job(n, RunConfig()) for n in ("a", "b", "c")]
    done, failed = [], []
    with pytest.raises(batch.BatchFailed) as err:
        batch.run_jobs(jobs, tmp_path, workers=workers, on_done=lambda n, m: done.append(n),
                       on_failed=lambda n, why: failed.append((n, why)))  # fmt: skip
    assert err.value.results == {"a": {"job": "a"}, "c": {"job": "c"}} and sorted(done) == ["a", "c"]
    assert set(err.value.failures) == {"b"} and err.value.failures["b"].startswith("ValueError: the eye-in-hand")
    assert failed == [("b", err.value.failures["b"])]
    assert "1 of 3 runs failed" in str(err.value) and str(tmp_path / "b" / batch.ERROR_FILE) in str(err.value)
    text = (tmp_path / "b" / batch.ERROR_FILE).read_text()
    assert text.startswith(err.value.failures["b"] + "\n\n") and "Traceback" in text and "_stand_in" in text
    assert not (tmp_path / "b" / "metrics.json").exists()
    # a rerun retries only the failed run; once it succeeds its error.txt is gone
    monkeypatch.setattr(batch, "_execute", lambda job, out: {"job": job.name, "retried": True})
    assert batch.run_jobs(jobs, tmp_path, workers=workers) == {
        "a": {"job": "a"}, "b": {"job": "b", "retried": True}, "c": {"job": "c"},
    }  # fmt: skip
    assert not (tmp_path / "b" / batch.ERROR_FILE).exists()


def test_a_sweep_lists_a_failed_trial_with_its_reason(tmp_path, monkeypatch):
    def trial(job, out):
        if job.config.seed == 1:
            raise RuntimeError("boom")
        return {"steady_rms_px": 1.0, "stable": True}

    monkeypatch.setattr(batch, "_execute", trial)
    spec = SweepSpec(grid={"seed": [0, 1, 2]})
    with pytest.raises(batch.BatchFailed) as err:
        run_sweep(_base(), spec, tmp_path / "sw", workers=1)
    assert len(err.value.results) == 2 and list(err.value.failures.values()) == ["RuntimeError: boom"]
    with open(tmp_path / "sw" / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["seed"] for r in rows] == ["0", "1", "2"]
    assert [r["error"] for r in rows] == ["", "RuntimeError: boom", ""]
    assert [r["steady_rms_px"] for r in rows] == ["1.0", "", "1.0"]


@pytest.mark.slow
def test_reproduce_with_a_failing_run_summarizes_the_others_and_retries_it(tmp_path, monkeypatch, capsys):
    real = closed_loop.run_closed_loop

    def failing(cfg, *a, **k):
        if cfg.seed == 1 and cfg.controller == "hybrid" and cfg.motion.kind == "circle":
            raise ValueError("the eye-in-hand camera does not see the target's three markers at the start")
        return real(cfg, *a, **k)

    monkeypatch.setattr(batch, "run_closed_loop", failing)
    cfg = _tiny_toml(tmp_path, '[reproduce]\nseeds = 2\nworkers = 1\ncontrollers = ["hybrid", "reference"]\n')
    out = tmp_path / "rep"
    assert cli.main(["reproduce", str(cfg), "--out", str(out), "--quiet"]) == cli.EXIT_FAILED_RUNS
    err = capsys.readouterr().err
    assert "1 of 8 runs failed" in err and "circle_hybrid_s1: ValueError: the eye-in-hand camera" in err
    rows = {(r["motion"], r["controller"]): r for r in json.loads((out / "summary.json").read_text())}
    assert rows["circle", "hybrid"]["seeds"] == 1 and rows["circle", "hybrid"]["seeds_planned"] == 2
    assert all(r["seeds"] == 2 for k, r in rows.items() if k != ("circle", "hybrid"))
    md = (out / "summary.md").read_text()
    assert "Partial: 7 of 8" in md and "- circle_hybrid_s1: ValueError" in md
    assert (out / "figures" / "circle_trajectories.png").is_file()  # seed 0 of both controllers finished
    assert (out / "runs" / "circle_hybrid_s1" / batch.ERROR_FILE).is_file()
    ran = []
    monkeypatch.setattr(batch, "run_closed_loop", lambda cfg, *a, **k: ran.append(cfg.seed) or real(cfg, *a, **k))
    assert cli.main(["reproduce", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert ran == [1] and "Failed" not in (out / "summary.md").read_text()


def test_the_robustness_figure_draws_a_line_per_grid_value_but_the_seed(tmp_path):
    """A sweep whose grid crosses the controller with another axis (``configs/swing_realsense.toml``: the fruit
    filter's harmonic bank) gets one line per controller and value, the seed as the band."""
    from harvestvs.studies.sweep import write_table
    from harvestvs.trials.plots import line_keys

    grid = {"seed": [0, 1], "estimator.swing_bank_hz": [[], [0.5, 1.0, 1.5, 2.0]], "controller": ["hybrid", "oracle"]}
    spec = SweepSpec(grid=grid, oat={"motion.frequency": [0.2, 0.5]})
    assert line_keys(spec.grid) == ("controller", "estimator.swing_bank_hz")
    assert line_keys({"controller": ["hybrid"], "seed": [0]}) == ("controller",)
    assert line_keys({"seed": [0]}) == ("controller",)
    out = tmp_path / "sw"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"oat": spec.oat, "grid": spec.grid, "trials": []}))
    rows = [dict(t.overrides, steady_rms_px=1.0 + i, stable=True) for i, t in enumerate(spec.trials())]
    write_table(rows, out)
    assert cli.main(["plot", str(out)]) == 0
    assert (out / "figures" / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
