"""``harvestvs config``: every key with its default, range, unit and meaning; ``--dump`` a complete, replayable TOML."""

from __future__ import annotations

import tomllib

import pytest

from harvestvs import keys
from harvestvs.cli import main
from harvestvs.config import from_dict
from harvestvs.trials.closed_loop import RunConfig
from harvestvs.trials.harvest import HarvestConfig


@pytest.mark.parametrize("cls", [RunConfig, HarvestConfig])
def test_every_key_says_what_it_means(cls):
    items = keys.leaves(cls)
    missing = [leaf.key for leaf in items if len(leaf.meaning) < 8]
    assert not missing, f"give these fields a docstring: {missing}"
    assert len({leaf.key for leaf in items}) == len(items)


def test_meaning_unit_and_range_come_from_the_field():
    leaf = next(x for x in keys.leaves(RunConfig) if x.key == "sensor.rate_hz")
    assert leaf.unit == "Hz" and leaf.allowed == "in (0, 1000]" and leaf.default == 30.0
    assert leaf.meaning.startswith("Frame rate [Hz] of both cameras")
    choice = next(x for x in keys.leaves(RunConfig) if x.key == "controller")
    assert choice.allowed == "hybrid | paper | reference | oracle" and "(" in choice.meaning  # not cut inside ()


def test_the_table_lists_every_key(capsys):
    assert main(["config"]) == 0
    out = capsys.readouterr().out
    for leaf in keys.leaves(RunConfig):
        assert f"\n{leaf.key} " in out
    assert f"{len(keys.leaves(RunConfig))} keys (run)" in out
    assert main(["config", "--grep", "identify"]) == 0
    assert capsys.readouterr().out.splitlines()[2].startswith("gains.identify ")


@pytest.mark.parametrize(
    ("args", "cls"),
    [
        (["config", "--dump"], RunConfig),
        (["config", "configs/reproduce_realsense.toml", "--set", "gains.lam=2.5", "--dump"], RunConfig),
        (["config", "configs/harvest_row.toml", "--dump"], HarvestConfig),
        (["config", "--harvest", "--dump"], HarvestConfig),
    ],
)
def test_the_dump_is_complete_and_reads_back_as_the_same_config(args, cls, capsys, monkeypatch):
    from pathlib import Path

    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    assert main(args) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)
    cfg = from_dict(cls, data, "<dump>")
    if "--set" in args:
        assert cfg.gains.lam == 2.5 and cfg.sensor.preset == "realsense_d435"
    else:
        assert (cfg == cls()) == ("configs/harvest_row.toml" not in args)
    set_keys = sum(1 for line in text.splitlines() if " = " in line and not line.startswith("#"))
    unset = sum(1 for leaf in keys.leaves(cls, cfg) if leaf.default is None)
    assert set_keys + unset == len(keys.leaves(cls))


def test_a_bad_key_in_the_file_or_set_is_one_line(capsys):
    assert main(["config", "--set", "gains.lamda=2"]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'gains.lamda'" in err and err.count("\n") == 1
