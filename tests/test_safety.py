"""The safety layer on its own (no MuJoCo): enable step, limits, faults, hold -> ramp -> stop, every knob."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvestvs.hardware.safety import SafetyConfig, SafetyLayer
from harvestvs.robot.params import UR5
from harvestvs.validation import FieldError

Q = np.array([1.2, -1.9, 1.7, -1.2, -1.57, 0.3])
DT = 2e-3


def layer(**kw: object) -> SafetyLayer:
    return SafetyLayer(SafetyConfig(**kw), DT)  # type: ignore[arg-type]


def running(**kw: object) -> SafetyLayer:
    s = layer(**kw)
    s.filter(0.0, Q, np.zeros(6), np.zeros(6), None, 0.0)
    s.enable(0.0)
    return s


def test_disabled_layer_holds_and_enabled_one_passes_the_command() -> None:
    s = layer()
    g = s.gravity(Q)  # type: ignore[misc]
    tau = g + np.array([5.0, -3.0, 2.0, 0.5, -0.5, 0.2])
    out = s.filter(0.0, Q, np.zeros(6), tau, None, 0.0)
    assert out.state == "disabled" and np.allclose(out.tau, g)  # at the hold pose, at rest: gravity only
    s.enable(0.0)
    out = s.filter(DT, Q, np.zeros(6), tau, np.full(6, 0.1), 0.0)
    assert out.state == "running" and np.allclose(out.tau, tau) and np.allclose(out.dq_r, 0.1)


def test_torque_is_clipped_its_rise_rate_limited_and_effort_shed_at_once() -> None:
    s = running()
    g = s.gravity(Q)  # type: ignore[misc]
    lim = np.asarray(UR5.torque_limit)
    out1 = s.filter(DT, Q, np.zeros(6), g, None, 0.0)
    big = np.clip(g + 1.5 * lim, -1.9 * lim, 1.9 * lim)  # under torque_stop (2x): clipped, not a fault
    out2 = s.filter(2 * DT, Q, np.zeros(6), big, None, 0.0)
    rate = np.asarray(s.cfg.torque_rate) * DT
    assert out2.state == "running"
    assert np.allclose(out2.tau, np.minimum(out1.tau + rate, lim))  # the rise limited to one period's rate
    out3 = s.filter(3 * DT, Q, np.zeros(6), g, None, 0.0)
    assert np.allclose(out3.tau, g)  # back to gravity in one period
    assert s.worst.torque_ratio <= 1.0 + 1e-12 and s.worst.clipped_steps >= 1


@pytest.mark.parametrize(
    ("tau", "q", "reason"),
    [
        (np.full(6, np.nan), Q, "non-finite command"),
        (np.array([0, 0, 0, 0, 0, 3.0 * 28]), Q, "commanded"),
        (np.zeros(6), np.array([1.2, -1.9, np.pi - 0.01, -1.2, -1.57, 0.3]), "limit"),
    ],
)
def test_a_fault_holds_then_ramps_then_stops_on_time(tau: np.ndarray, q: np.ndarray, reason: str) -> None:
    s = running(hold_s=0.1, ramp_s=0.05)
    t, states = DT, []
    while t < 0.3:
        out = s.filter(t, q, np.zeros(6), tau, None, 0.0)
        states.append((t, out.state, out.brake))
        t += DT
    assert reason in s.events[1].reason and s.events[1].state == "hold"
    t_hold = s.events[1].t
    ramp = next(t for t, st, _ in states if st == "ramp")
    stop = next(t for t, st, b in states if st == "stopped" and b)
    assert ramp - t_hold == pytest.approx(0.1, abs=DT) and stop - ramp == pytest.approx(0.05, abs=DT)
    assert all(np.isfinite(x) for x in s.filter(t, q, np.zeros(6), tau, None, 0.0).tau)


def test_non_finite_state_brakes_at_once() -> None:
    s = running()
    out = s.filter(DT, np.full(6, np.nan), np.zeros(6), np.zeros(6), None, 0.0)
    assert out.state == "stopped" and out.brake and np.all(out.tau == 0)


def test_hold_ramps_the_pd_down_to_gravity() -> None:
    s = running(hold_s=0.0, ramp_s=0.1)
    s.fault(DT, "test")
    q_off = Q + 0.01
    g = s.gravity(q_off)  # type: ignore[misc]
    half = s.filter(DT + 0.05, q_off, np.zeros(6), np.zeros(6), None, 0.0)  # into the ramp (hold_s = 0)
    assert half.state == "ramp"
    pd = -np.asarray(s.cfg.hold_kp) * 0.01
    # half way through the ramp: half the PD (the rate limit may hold the first step back; its rise only)
    assert np.all(np.abs(half.tau - g) <= np.abs(pd) + 1e-9)
    s.filter(DT + 0.1, q_off, np.zeros(6), np.zeros(6), None, 0.0)
    end = s.filter(DT + 0.2, q_off, np.zeros(6), np.zeros(6), None, 0.0)
    assert end.state == "stopped" and np.allclose(end.tau, g)


def test_joint_wall_drops_the_outward_push_and_pushes_back() -> None:
    s = running()
    lim = UR5.position_limit[2]
    q = Q.copy()
    q[2] = lim - 0.05  # inside the 0.15 rad wall, outside the 0.03 stop
    g = s.gravity(q)  # type: ignore[misc]
    push = g.copy()
    push[2] += 40.0  # outward (q3 > 0)
    out = s.filter(DT, q, np.zeros(6), push, np.full(6, 0.5), 0.0)
    assert out.state == "running"
    assert out.tau[2] - g[2] == pytest.approx(-s.cfg.wall_stiffness[2] * 0.10, rel=1e-9)
    assert out.dq_r[2] == 0.0 and out.dq_r[0] == 0.5


def test_speed_over_the_limit_is_damped_and_far_over_it_faults() -> None:
    s = running()
    g = s.gravity(Q)  # type: ignore[misc]
    dq = np.zeros(6)
    dq[0] = 2.2  # over 2.0, under 1.4 x 2.0
    out = s.filter(DT, Q, dq, g + np.array([30.0, 0, 0, 0, 0, 0]), None, 0.0)
    assert out.state == "running" and out.tau[0] - g[0] == pytest.approx(-s.cfg.speed_damping[0] * 0.2)
    dq[0] = 3.0
    assert s.filter(2 * DT, Q, dq, g, None, 0.0).state == "hold"


def test_workspace_box_faults_before_the_tool_leaves() -> None:
    s0 = layer()
    p, _ = s0.tool_point(Q)
    s = running(workspace_hi=(p[0] + 0.05, 1.0, 1.2), workspace_margin=0.03, lookahead_s=0.0)
    assert s.filter(DT, Q, np.zeros(6), s.gravity(Q), None, 0.0).state == "running"  # type: ignore[misc]
    s2 = running(workspace_hi=(p[0] + 0.02, 1.0, 1.2), workspace_margin=0.03, lookahead_s=0.0)
    assert s2.filter(DT, Q, np.zeros(6), s2.gravity(Q), None, 0.0).state == "hold"  # type: ignore[misc]


def test_tool_point_jacobian_matches_finite_differences() -> None:
    s = layer()
    _, J = s.tool_point(Q)
    h = 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        fd = (s.tool_point(Q + e)[0] - s.tool_point(Q - e)[0]) / (2 * h)
        assert np.allclose(J[:, j], fd, atol=1e-8)


def test_stale_frames_hold_and_resume_or_ramp() -> None:
    s = running(stale_s=0.1, hold_s=0.2)
    g = s.gravity(Q)  # type: ignore[misc]
    assert s.filter(DT, Q, np.zeros(6), g, None, 0.05).state == "running"
    assert s.filter(2 * DT, Q, np.zeros(6), g, None, 0.11).state == "hold"
    assert s.filter(3 * DT, Q, np.zeros(6), g, None, 0.0).state == "running"  # frames back within hold_s
    s.filter(4 * DT, Q, np.zeros(6), g, None, 0.2)
    assert s.filter(0.3, Q, np.zeros(6), g, None, 0.5).state == "ramp"  # none back: ramps down


def test_bad_safety_config_is_a_clear_error() -> None:
    with pytest.raises(FieldError, match="6 entries"):
        SafetyConfig(speed_limit=(1.0, 1.0))
    with pytest.raises(FieldError, match="position_stop"):
        SafetyConfig(position_stop=0.2, position_margin=0.1)
    with pytest.raises(FieldError, match="workspace_hi"):
        SafetyConfig(workspace_lo=(0, 0, 0), workspace_hi=(0.05, 1, 1))


def _battery(cfg: SafetyConfig) -> list[np.ndarray]:
    """The layer's outputs over a fixed set of situations (near limits, fast, big commands, stale, holds)."""
    out: list[np.ndarray] = []
    lim = np.asarray(UR5.position_limit)
    situations = [
        (Q, np.zeros(6), 0.0),
        (Q, np.array([2.3, 0, 0, 2.8, 0, 0]), 0.0),
        (np.where(np.arange(6) == 2, lim - 0.1, Q), np.array([0, 0, 0.3, 0, 0, 0]), 0.0),
        (Q, np.zeros(6), 0.2),
        (Q, np.zeros(6), 0.3),
        (Q + np.array([0.05, 0, 0, 0, 0, 0]), np.zeros(6), 0.0),  # the tool a few cm from where it was
    ]
    for q, dq, age in situations:
        s = SafetyLayer(cfg, DT)
        s.filter(0.0, Q + 0.02, np.zeros(6), np.zeros(6), None, 0.0)
        s.enable(0.0)
        g = s.gravity(q)  # type: ignore[misc]
        for k, tau in enumerate((g + 20.0, g + np.asarray(UR5.torque_limit) * 1.8, g - 5.0)):
            r = s.filter((k + 1) * DT, q, dq, tau, np.full(6, 1.8), age)
            out += [r.tau, r.dq_r]
        for k in range(1, 6):  # through hold and ramp
            s.fault(0.01, "probe") if k == 1 else None
            t = 0.01 + k * 0.3
            r = s.filter(t, Q + 0.05 * k, np.full(6, 0.1), np.zeros(6), None, age)
            out += [r.tau, r.dq_r, np.array([len(s.events)])]
    p, _ = SafetyLayer(cfg, DT).tool_point(Q)
    out.append(p)
    s = SafetyLayer(cfg, DT)
    s.filter(0.0, Q, np.zeros(6), np.zeros(6), None, 0.0)
    s.enable(0.0)
    out.append(np.array([len(s.events), s.filter(DT, Q, np.full(6, 0.5), np.zeros(6), None, 0.0).state == "hold"]))
    return out


def _bent(name: str, value: object) -> object:
    if name in ("workspace_lo", "workspace_hi"):
        p, _ = SafetyLayer(SafetyConfig(), DT).tool_point(Q)
        return tuple(p - 0.05) if name == "workspace_lo" else tuple(p + 0.05)
    if isinstance(value, tuple):
        return tuple(0.5 * v if v else 1.0 for v in value)
    if name == "lookahead_s":
        return 2.0
    if name == "speed_stop":
        return 1.1  # the battery's 1.15x speed then faults
    if name == "torque_stop":
        return 1.6  # the battery's 1.8x command then faults
    return 0.5 * value  # type: ignore[operator]


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(SafetyConfig)])
def test_every_safety_key_changes_what_the_layer_does(name: str) -> None:
    base = SafetyConfig()
    if name == "position_margin":
        bent = SafetyConfig(position_margin=0.3)
    elif name == "position_stop":
        bent = SafetyConfig(position_stop=0.12)
    elif name == "workspace_margin":
        p, _ = SafetyLayer(base, DT).tool_point(Q)
        box = {"workspace_lo": tuple(p - 0.1), "workspace_hi": tuple(p + 0.1)}
        base, bent = SafetyConfig(**box, lookahead_s=0.0), SafetyConfig(**box, lookahead_s=0.0, workspace_margin=0.095)
    else:
        bent = dataclasses.replace(base, **{name: _bent(name, getattr(base, name))})
    a, b = _battery(base), _battery(bent)
    assert any(x.shape != y.shape or not np.allclose(x, y) for x, y in zip(a, b, strict=True)), name
