"""Golden runs: seed 0 of the README's headline conditions (20 s, the configs the headline table runs), each steady
RMS image error pinned within 3 % of the value in docs/results.md (measured 2026-12-22, with the blend of DECISIONS 30), and the ordering the
headline claims (the hybrid below the paper's laws, both well below the eye-in-hand reference).

A change that moves one of these changes the method's numbers: re-run ``harvestvs report docs/results.toml --run``
and update the pins with the new table in the same commit.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest

from harvestvs.config import from_dict, read_toml
from harvestvs.trials.closed_loop import RunConfig, run_closed_loop

pytestmark = pytest.mark.slow
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TOLERANCE = 0.03
"""Relative: the runs are deterministic; this leaves room for another BLAS or numpy, not for a changed method."""
PINNED = {
    ("reproduce.toml", "circle", "hybrid"): 0.2164,
    ("reproduce.toml", "circle", "paper"): 1.147,
    ("reproduce.toml", "circle", "reference"): 3.0455,
    ("reproduce.toml", "rectangle", "hybrid"): 0.2413,
    ("reproduce_realsense.toml", "circle", "hybrid"): 3.0457,
}
"""Steady RMS image error [px] of seed 0 (``runs/results/*/runs/<motion>_<controller>_s0/metrics.json``)."""


@cache
def _rms(config: str, motion: str, controller: str) -> float:
    data = read_toml(CONFIGS / config)
    data.pop("reproduce", None)
    data |= {"controller": controller, "seed": 0}
    data.setdefault("motion", {})["kind"] = motion
    m = run_closed_loop(from_dict(RunConfig, data, config)).metrics
    assert m["stable"], (config, motion, controller)
    return float(m["steady_rms_px"])


CIRCLE = [("reproduce.toml", "circle", c) for c in ("hybrid", "paper", "reference")]


@pytest.mark.parametrize("key", sorted(set(PINNED) - set(CIRCLE)))
def test_a_headline_run_gives_its_pinned_error(key):
    assert _rms(*key) == pytest.approx(PINNED[key], rel=TOLERANCE)


def test_the_paper_circle_gives_its_pinned_errors_in_the_headline_order():
    hybrid, paper, reference = (_rms(*key) for key in CIRCLE)
    for key, got in zip(CIRCLE, (hybrid, paper, reference), strict=True):
        assert got == pytest.approx(PINNED[key], rel=TOLERANCE), key
    assert hybrid < 0.5 * paper < 0.5 * reference
