"""Run directories under failure: clashing runs, a full disk, replay from config.toml, Ctrl-C and kill -9."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harvestvs import cli
from harvestvs.batches import rundir
from harvestvs.io import atomic_write_bytes

pytestmark = pytest.mark.slow  # whole simulations; `pytest -m "not slow"` skips them

TINY = "duration = 1.2\nsteady_from = 0.5\n[spiral]\napproach_s = 1.0\n[scene]\napples_per_tree = 1\nn_trees = 1\n"


def _tiny(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY + extra)
    return p


def test_a_second_run_into_a_busy_directory_is_refused(tmp_path, capsys):
    out = tmp_path / "r"
    with rundir.locked(out):
        code = cli.main(["run", str(_tiny(tmp_path)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "in use by another harvestvs process" in err and str(out) in err and "\n" not in err
    assert not (out / "config.json").exists()
    assert cli.main(["run", str(_tiny(tmp_path)), "--out", str(out), "--quiet"]) == 0  # free again


def test_a_full_disk_leaves_no_metrics_and_one_clear_line(tmp_path, capsys, monkeypatch):
    def full(path, payload):
        if Path(path).name in ("trajectory.npz", "image_trajectories.png"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        atomic_write_bytes(path, payload)

    for module in ("harvestvs.batches.rundir", "harvestvs.trials.plots"):
        monkeypatch.setattr(f"{module}.atomic_write_bytes", full)
    out = tmp_path / "r"
    code = cli.main(["run", str(_tiny(tmp_path)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "No space left on device" in err and "trajectory.npz" in err and "\n" not in err
    assert (out / "config.json").is_file() and not (out / "metrics.json").exists()
    monkeypatch.setattr("harvestvs.batches.rundir.atomic_write_bytes", atomic_write_bytes)  # npz fits, figures do not
    assert cli.main(["run", str(_tiny(tmp_path)), "--out", str(out), "--quiet"]) == 2
    assert (out / "trajectory.npz").is_file() and not (out / "metrics.json").exists()


def test_config_toml_replays_the_run_bit_for_bit(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    sets = ["--set", "seed=4", "--set", "sensor.pixel_noise=0.3", "--set", "motion.kind='rectangle'"]
    assert cli.main(["run", str(_tiny(tmp_path)), *sets, "--out", str(a), "--quiet"]) == 0
    assert cli.main(["run", str(a / "config.toml"), "--out", str(b), "--quiet"]) == 0
    ja, jb = (json.loads((d / "config.json").read_text())["run"] for d in (a, b))
    assert ja == jb
    with np.load(a / "trajectory.npz") as za, np.load(b / "trajectory.npz") as zb:
        assert za.files == zb.files
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k])
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert {k: v for k, v in ma.items() if k != "wall_time_s"} == {k: v for k, v in mb.items() if k != "wall_time_s"}


def _spawn(args: list[str]) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "harvestvs.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group, as a shell gives a job
        env=env,
    )


def _group(pgid: int) -> list[int]:
    """Live (non-zombie) processes of process group ``pgid``, from /proc."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[2]) == pgid:
            members.append(int(stat.parent.name))
    return members


def _wait_for(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def _summary(out: Path) -> dict[tuple[str, str], dict]:
    rows = json.loads((out / "summary.json").read_text())
    return {(r["motion"], r["controller"]): r for r in rows}


def _metrics(out: Path) -> dict[str, dict]:
    return {
        p.parent.name: {k: v for k, v in json.loads(p.read_text()).items() if k != "wall_time_s"}
        for p in sorted((out / "runs").glob("*/metrics.json"))
    }


@pytest.mark.slow
def test_ctrl_c_stops_reproduce_fast_with_a_partial_summary_and_resume_matches(tmp_path):
    # runs long enough (~0.3 s each) that Ctrl-C lands while most are still to do, however fast the loop gets
    cfg = tmp_path / "rep.toml"
    table = '[reproduce]\nseeds = 2\nworkers = 2\ncontrollers = ["hybrid", "reference"]\n'
    cfg.write_text(_tiny(tmp_path, table).read_text().replace("duration = 1.2", "duration = 3.5"))
    out = tmp_path / "rep"
    proc = _spawn(["reproduce", str(cfg), "--out", str(out), "--quiet"])
    assert _wait_for(lambda: len(list((out / "runs").glob("*/metrics.json"))) >= 2, 120), proc.stderr
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    code = proc.wait(timeout=30)
    elapsed = time.monotonic() - t0
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert code == 130, err
    assert elapsed < 5.0, f"took {elapsed:.1f} s to stop"
    print(f"reproduce stopped {elapsed:.2f} s after SIGINT")
    assert "partial summary" in err and "Traceback" not in err
    partial = _summary(out)
    finished = sum(r["seeds"] for r in partial.values())
    assert 2 <= finished < 8 and all(r["seeds_planned"] == 2 for r in partial.values())
    assert "Partial" in (out / "summary.md").read_text()
    assert _wait_for(lambda: not _group(proc.pid), 5)
    # resume, and compare with an uninterrupted reproduction
    assert cli.main(["reproduce", str(cfg), "--out", str(out), "--quiet"]) == 0
    ref = tmp_path / "ref"
    assert cli.main(["reproduce", str(cfg), "--out", str(ref), "--quiet"]) == 0
    assert _metrics(out) == _metrics(ref) and len(_metrics(out)) == 8
    drop = {"wall_time_s"}
    assert {k: {c: v for c, v in r.items() if c not in drop} for k, r in _summary(out).items()} == {
        k: {c: v for c, v in r.items() if c not in drop} for k, r in _summary(ref).items()
    }


@pytest.mark.slow
def test_kill_9_of_the_parent_leaves_no_orphan_workers(tmp_path):
    cfg = (
        _tiny(tmp_path, "[reproduce]\nseeds = 4\nworkers = 2\n")
        .read_text()
        .replace("duration = 1.2", "duration = 40.0")
    )
    (tmp_path / "long.toml").write_text(cfg)
    out = tmp_path / "rep"
    proc = _spawn(["reproduce", str(tmp_path / "long.toml"), "--out", str(out), "--quiet"])
    # the workers are running trials once their run directories appear
    assert _wait_for(lambda: len(list((out / "runs").glob("*/config.json"))) >= 2, 120)
    group = _group(proc.pid)
    assert len(group) >= 3, group  # parent + 2 workers
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    gone = _wait_for(lambda: not _group(proc.pid), 5)
    assert gone, "workers kept running after their parent was killed"
    done = len(list((out / "runs").glob("*/metrics.json")))
    time.sleep(1.0)
    assert len(list((out / "runs").glob("*/metrics.json"))) == done  # nobody finishes trials any more


def _finish_b_first(args):
    """A stand-in worker: "b" writes its metrics.json and never reports back; "a" reports once "b" has."""
    job, root = args
    out = Path(root) / job.name
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps({"job": job.name}))
    if job.name == "b":
        time.sleep(60)  # finished on disk, its result still on the way when Ctrl-C comes
    else:
        assert _wait_for(lambda: (Path(root) / "b" / "metrics.json").is_file(), 30)
    return job.name, {"job": job.name}


@pytest.mark.skipif(sys.platform != "linux", reason="relies on fork inheriting the stand-in worker")
def test_ctrl_c_keeps_a_run_that_finished_on_disk_before_its_result_arrived(tmp_path, monkeypatch):
    from harvestvs.batches import batch
    from harvestvs.trials.closed_loop import RunConfig

    monkeypatch.setattr(batch, "_run_star", _finish_b_first)

    seen = []

    def ctrl_c(name, metrics):  # Ctrl-C as the first result arrives
        seen.append(name)
        if len(seen) == 1:
            raise KeyboardInterrupt

    jobs = [batch.Job("a", RunConfig()), batch.Job("b", RunConfig())]
    with pytest.raises(batch.BatchInterrupted) as stop:
        batch.run_jobs(jobs, tmp_path, workers=2, on_done=ctrl_c)
    assert stop.value.results == {"a": {"job": "a"}, "b": {"job": "b"}} and seen == ["a", "b"]


def test_an_interrupt_inside_a_compiled_call_ends_as_an_interrupt(monkeypatch, capsys):
    """Ctrl-C landing inside a numba call surfaces as ``SystemError`` with the KeyboardInterrupt as its cause: the
    command still ends as an interrupt (exit 130, one line), not as an internal error."""

    def interrupted(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as stop:
            raise SystemError("CPUDispatcher(<function chain_poses>) returned a result with an exception set") from stop

    monkeypatch.setattr(cli, "build_parser", _parser_with(cli.build_parser, "run", interrupted))
    assert cli.main(["run", "--out", "x"]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err and "internal error" not in err


def _parser_with(build, command, func):
    def patched():
        p = build()
        for action in p._subparsers._group_actions:  # type: ignore[union-attr]
            action.choices[command].set_defaults(func=func)
        return p

    return patched
