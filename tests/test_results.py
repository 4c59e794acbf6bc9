"""Results as objects: one definition of every metric, ``load_run`` from a run directory, tables and plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import harvestvs
from harvestvs import cli
from harvestvs.batches.rundir import RunDirError
from harvestvs.trials.results import METRICS, SCALAR_METRICS, RunResult

pytestmark = pytest.mark.slow  # runs a simulation

TINY = "duration = 0.6\nsteady_from = 0.2\n[spiral]\napproach_s = 0.5\n[scene]\napples_per_tree = 1\nn_trees = 1\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("results")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    out = root / "run"
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet", "--set", "seed=3"]) == 0
    return out


def test_a_run_writes_exactly_the_defined_metrics(run_dir):
    written = json.loads((run_dir / "metrics.json").read_text())
    assert list(written) == [k for k in written if k in METRICS]  # every written key is defined ...
    assert set(written) == set(METRICS)  # ... and every defined metric is written
    for k in SCALAR_METRICS:
        assert not isinstance(written[k], list), k
    assert all(len(written[k]) == 6 for k, m in METRICS.items() if m.per_joint)


def test_load_run_gives_back_what_the_run_wrote(run_dir):
    r = harvestvs.load_run(run_dir)
    assert isinstance(r, RunResult)
    assert r.config.seed == 3 and r.config.duration == 0.6
    assert r.metrics == json.loads((run_dir / "metrics.json").read_text())
    with np.load(run_dir / "trajectory.npz") as z:
        for k in z.files:
            np.testing.assert_array_equal(r.series[k], z[k])
    table = r.metric_table()
    assert [row[0] for row in table] == list(METRICS)
    assert table[0][2] == "px" and table[0][1] == r.metrics["steady_rms_px"]


def test_to_pandas_has_one_row_per_sample_and_named_channels(run_dir):
    r = harvestvs.load_run(run_dir)
    df = r.to_pandas()
    n = len(r.series["t"])
    assert df.shape[0] == n and df.index.name == "t"
    np.testing.assert_array_equal(df["y.u2"].to_numpy(), r.series["y"][:, 3])
    np.testing.assert_array_equal(df["y_d.d3"].to_numpy(), r.series["y_d"][:, 8])
    np.testing.assert_array_equal(df["tau.6"].to_numpy(), r.series["tau"][:, 5])
    assert "theta_norms.mapping" in df.columns
    width = sum(1 if a.ndim == 1 else a.reshape(n, -1).shape[1] for a in r.series.values())
    assert df.shape[1] == width - 1  # every channel, t as the index


def test_plot_returns_a_figure_or_writes_the_run_figures(run_dir, tmp_path):
    r = harvestvs.load_run(run_dir)
    fig = r.plot()
    assert len(fig.axes) == 3
    paths = r.plot(tmp_path / "figs")
    assert isinstance(paths, list) and all(Path(p).stat().st_size > 1000 for p in paths)


def test_load_run_errors_are_clear(run_dir, tmp_path):
    with pytest.raises(RunDirError, match="not a directory"):
        harvestvs.load_run(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RunDirError, match=r"metrics\.json: not found"):
        harvestvs.load_run(empty)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.json").write_text("{not json")
    with pytest.raises(RunDirError, match="not valid JSON"):
        harvestvs.load_run(bad)
    (bad / "metrics.json").write_text("{}")
    with pytest.raises(RunDirError, match=r"config\.json"):
        harvestvs.load_run(bad)
