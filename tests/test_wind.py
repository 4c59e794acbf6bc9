"""Wind: a calm orchard stays still; a breeze and gusts sway the twigs near the base by the documented amounts and
frequencies, and nothing far from the base moves."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from harvestvs.sim.scene import build_orchard
from harvestvs.sim.wind import ACTIVE_M, FADE_M, Wind, WindConfig
from harvestvs.trials.harvest import HarvestConfig, harvest_scene
from harvestvs.validation import FieldError

DT = 2e-3


@pytest.fixture(scope="module")
def orchard():
    return build_orchard(replace(harvest_scene(), n_trees=4))


def _sway(orchard, preset, seconds=60.0, seed=0):
    w = Wind(WindConfig(preset=preset), orchard, DT, np.random.default_rng(seed))
    xs = []
    for k in range(round(seconds / DT)):
        w._advance()
        if k % 10 == 0:
            xs.append(w.x[:, 0].copy())
    return w, np.array(xs)[round(10 / (10 * DT)) :]  # after 10 s


def test_a_calm_orchard_stays_still(orchard):
    assert HarvestConfig().wind.preset == "calm" and WindConfig().still
    data = orchard.make_data()
    before = data.mocap_pos.copy()
    w = Wind(WindConfig(), orchard, DT, np.random.default_rng(0))
    for _ in range(100):
        w.apply(data, -3.0, np.ones(len(orchard.apples), bool))
    assert np.array_equal(data.mocap_pos, before)
    assert WindConfig(preset="gusty", mean_speed=0.0).still  # a part overrides the preset


@pytest.mark.parametrize(("preset", "rms_cm", "peak_cm", "hz"), [
    ("breeze", (0.8, 2.5), (2.0, 9.0), (0.25, 1.0)),
    ("gusty", (1.8, 4.5), (6.0, 16.0), (0.4, 1.6)),
])  # fmt: skip
def test_breeze_and_gusts_sway_the_twigs_as_documented(orchard, preset, rms_cm, peak_cm, hz):
    w, xs = _sway(orchard, preset)
    rms, peak = 100 * np.sqrt(np.mean(xs**2, axis=0)), 100 * np.max(np.abs(xs), axis=0)
    assert rms_cm[0] < np.median(rms) < rms_cm[1] and peak_cm[0] < np.median(peak) < peak_cm[1]
    f = np.fft.rfftfreq(len(xs), 10 * DT)
    spec = np.abs(np.fft.rfft(xs - xs.mean(axis=0), axis=0)) ** 2
    f_peak = f[np.argmax(spec[1:], axis=0) + 1]
    assert hz[0] <= np.median(f_peak) <= hz[1]  # each twig sways near its own frequency
    assert np.corrcoef(f_peak, w.w / (2 * np.pi))[0, 1] > 0.5


def test_only_attached_twigs_near_the_base_move_and_the_sway_is_seeded(orchard):
    data = orchard.make_data()
    rest = data.mocap_pos.copy()
    w = Wind(WindConfig(preset="gusty"), orchard, DT, np.random.default_rng(1))
    attached = np.ones(len(orchard.apples), bool)
    attached[0] = False
    x_base = float(w.rest[1, 0])
    for _ in range(2000):
        w.apply(data, x_base, attached)
    moved = np.linalg.norm(data.mocap_pos[w.mocap] - rest[w.mocap], axis=1) > 1e-6
    far = np.abs(w.rest[:, 0] - x_base) >= ACTIVE_M + FADE_M
    assert not moved[0] and not moved[far].any() and moved[~far & attached].all()
    w2 = Wind(WindConfig(preset="gusty"), orchard, DT, np.random.default_rng(1))
    for _ in range(2000):
        w2._advance()
    np.testing.assert_array_equal(w2.x, w.x)


def test_wind_keys_are_checked():
    with pytest.raises(FieldError, match="preset"):
        WindConfig(preset="storm")  # type: ignore[arg-type]
    with pytest.raises(FieldError, match="twig_hz"):
        WindConfig(twig_hz=(2.0, 1.0))
    with pytest.raises(FieldError, match="mean_speed"):
        WindConfig(mean_speed=-1.0)
    assert WindConfig(preset="breeze", twig_hz=(0.5, 0.6)).twig_range == (0.5, 0.6)


def test_an_apple_on_its_stem_does_not_touch_the_wood_while_the_wind_blows():
    """In wind a hanging apple's mesh touches the arms and cups but not the wall's structure (a twig that moves while
    its branch stays put pinned apples on branches: 20-78 N on the stem); off its stem it touches it again; in calm
    nothing changes. Gusty wind alone, seed 2, 10 s near the base: two apples came off before, none now."""
    from harvestvs.sim.scene import APPLE_BITS, WORLD_BITS

    calm = build_orchard(replace(harvest_scene(), n_trees=4))
    Wind(WindConfig(), calm, DT, np.random.default_rng(0))
    gusty = build_orchard(replace(harvest_scene(), n_trees=4))
    w = Wind(WindConfig(preset="gusty"), gusty, DT, np.random.default_rng(0))
    for o, touches in ((calm, True), (gusty, False)):
        aff = o.model.geom_conaffinity[w.meshes[3]]
        assert len(aff) and bool(np.all(aff & WORLD_BITS[0])) is touches and np.all(aff & 2)  # the cups: always
    w.detached(3)
    assert np.all(gusty.model.geom_conaffinity[w.meshes[3]] == APPLE_BITS[1])


def test_gusts_alone_shake_no_apple_off():
    from harvestvs.harvest.agent import ArmInput
    from harvestvs.trials.harvest import HarvestEpisode

    ep = HarvestEpisode(HarvestConfig(seed=2, wind=WindConfig(preset="gusty")))
    d = ep.data
    for k in range(round(10.0 / ep.cfg.gains.dt)):
        for rig in ep.arms:
            d.ctrl[rig.act] = rig.agent.hold(
                ArmInput(k * ep.cfg.gains.dt, d.qpos[rig.qadr], d.qvel[rig.vadr], None, False)
            )
        ep.wind.apply(d, float(d.xpos[ep._base_body, 0]), ep.breaker.attached(d))
        ep._physics()
    assert ep.breaker.attached(d).all()
