"""The harvesting gear in the twin: suction cup (seal on touch only, leaks under sustained overload), the bin,
stem breaking with extra welds, and the collision monitor."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.collisions import CollisionMonitor
from harvestvs.sim.config import SceneConfig
from harvestvs.sim.gripper import SEAL_LEAK_S, SuctionCup
from harvestvs.sim.scene import BinInfo, build_orchard
from harvestvs.trials.harvest import harvest_scene
from harvestvs.validation import FieldError


@pytest.fixture(scope="module")
def orchard():
    return build_orchard(replace(harvest_scene(), n_trees=2, base_xy=(0.0, -1.0), fixed_cam_target=(0.0, 0.0, 0.9)))


def _seal_rows(data, cup):
    eq = cup.welds[cup.holding]
    return np.flatnonzero(
        (data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (data.efc_id[: data.nefc] == eq)
    )


def _touch(orchard, data, cup, apple=0):
    """Put the apple 1 mm into the cup's lip, on its axis (teleport the free apple, nothing else)."""
    m = orchard.model
    flange = data.site(orchard.arms[cup.arm].flange)
    axis = flange.xmat.reshape(3, 3)[:, 2]
    body = orchard.apples[apple].body
    adr = m.joint(f"{body}_free").qposadr[0]
    data.qpos[adr : adr + 3] = flange.xpos + (0.06 + orchard.apples[apple].shape.radius) * axis
    geom = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(body).id and m.geom_contype[g])
    for _ in range(3):
        mujoco.mj_forward(m, data)
        gap = mujoco.mj_geomDistance(m, data, cup.cup_geom, geom, 0.5, np.zeros(6))
        data.qpos[adr : adr + 3] -= (gap + 0.001) * axis
    mujoco.mj_forward(m, data)


def test_default_scene_has_no_harvest_gear():
    o = build_orchard(SceneConfig(n_trees=1, apples_per_tree=2))
    assert o.cups is None and o.bin is None and o.model.neq == len(o.apples)
    with pytest.raises(ValueError, match="suction_cup"):
        SuctionCup(o, 1)
    with pytest.raises(FieldError, match="end_effector"):
        SceneConfig(end_effector="gripper")  # type: ignore[arg-type]


def test_the_cup_seals_only_on_touch_without_a_jump_and_releases(orchard):
    data = orchard.make_data()
    cup = SuctionCup(orchard, 1)
    cup.set_vacuum(data, True)
    mujoco.mj_forward(orchard.model, data)
    assert cup.update(data) is None and cup.holding is None  # vacuum on, nothing touching: no seal
    _touch(orchard, data, cup)
    assert cup.update(data) == "sealed" and cup.holding == 0
    mujoco.mj_forward(orchard.model, data)
    rows = _seal_rows(data, cup)
    assert len(rows) == 6
    np.testing.assert_allclose(data.efc_pos[rows], 0.0, atol=1e-9)  # made where the apple is: no teleporting
    bits = (orchard.model.geom_contype[cup.cup_geom], orchard.model.geom_conaffinity[cup.cup_geom])
    cup.set_vacuum(data, False)
    assert cup.holding is None and not data.eq_active[cup.welds[0]]
    assert (orchard.model.geom_contype[cup.cup_geom], orchard.model.geom_conaffinity[cup.cup_geom]) != bits
    assert (
        tuple(int(b) for b in (orchard.model.geom_contype[cup.cup_geom], orchard.model.geom_conaffinity[cup.cup_geom]))
        == cup._bits
    )


def test_the_seal_leaks_under_sustained_overload_not_under_an_impulse(orchard):
    data = orchard.make_data()
    cup = SuctionCup(orchard, 1)
    cup.set_vacuum(data, True)
    _touch(orchard, data, cup)
    cup.update(data)
    cup.threshold = -1.0  # every force overloads it
    data.time = 1.0
    assert cup.update(data) is None and cup.holding == 0  # the first overloaded step: still sealed
    data.time = 1.0 + 0.5 * SEAL_LEAK_S
    assert cup.update(data) is None and cup.holding == 0
    data.time = 1.0 + SEAL_LEAK_S
    assert cup.update(data) == "seal_lost" and cup.holding is None and cup.seal_losses == 1


def test_stem_breaker_fast_path_with_suction_welds(orchard):
    data = orchard.make_data()
    br = StemBreaker(orchard)
    for _ in range(50):
        mujoco.mj_step(orchard.model, data)
    cup = SuctionCup(orchard, 0)
    cup.set_vacuum(data, True)
    _touch(orchard, data, cup, apple=1)
    cup.update(data)
    mujoco.mj_step(orchard.model, data)
    fast = br._fast_forces(data)
    assert fast is not None
    np.testing.assert_allclose(fast, br._general_forces(data), atol=1e-9)
    assert fast[1] > 0  # the touched apple's stem carries its weight


def test_bin_contains():
    b = BinInfo()
    assert b.contains(np.array(b.centre) + np.array([0.1, 0.0, 0.05]))
    assert not b.contains(np.array(b.centre) + np.array([0.0, 0.2, 0.05]))
    assert not b.contains(np.array(b.centre) + np.array([0.0, 0.0, -0.05]))


def test_collision_monitor_counts_wall_contacts_and_arm_arm(orchard):
    m = orchard.model
    data = orchard.make_data()
    mon = CollisionMonitor(orchard)
    mon.update(data, 0.0)
    assert sum(mon.counts.values()) == 0 and mon.min_arm_arm > 0
    # the base driven into the row: the arms hit the wall's structure
    data.qpos[m.joint("base_y").qposadr[0]] = 0.75
    mujoco.mj_forward(m, data)
    mon.update(data, 0.1)
    assert sum(v for k, v in mon.counts.items() if k != "arm_arm") > 0
    # both arms stretched toward each other: they overlap
    data = orchard.make_data()
    for k, q1 in ((0, np.pi), (1, 0.0)):
        names = orchard.arms[k]
        for i, q in enumerate([q1, 0.0, 0.0, 0.0, 0.0, 0.0]):
            data.qpos[m.joint(names.joint(i)).qposadr[0]] = q
    mujoco.mj_forward(m, data)
    mon2 = CollisionMonitor(orchard)
    mon2.update(data, 0.0)
    mon2.update(data, 0.01)
    assert mon2.counts["arm_arm"] == 1 and mon2.min_arm_arm < 0  # one contact episode, counted once


def test_eih_pitch_turns_the_optical_axis_toward_the_tool_axis():
    d = 0.3
    pitch = float(np.degrees(np.arctan(0.065 / d)))
    o = build_orchard(SceneConfig(n_trees=1, apples_per_tree=1, eih_pitch_deg=pitch))
    cam = o.camera("right_eih_cam").model
    p = np.linalg.inv(cam.T_parent_cam) @ np.array([0.0, 0.0, 0.025 + d, 1.0])  # on the tool axis
    np.testing.assert_allclose(cam.project(p[:3])[:2], [cam.intrinsics.u0, cam.intrinsics.v0], atol=1e-6)


def test_an_apple_released_from_a_still_cup_falls_instead_of_sleeping_in_the_air(orchard):
    """MuJoCo lets a body that has been still for a few steps sleep as soon as nothing awake holds it: an apple held
    still by the cup (the arm waits over the bin) used to hang in the air after the release (projected seed 0)."""
    from harvestvs.sim.holding import ArmHolder

    m = orchard.model
    data = orchard.make_data()
    cup = SuctionCup(orchard, 1)
    cup.set_vacuum(data, True)
    _touch(orchard, data, cup)
    assert cup.update(data) == "sealed"
    data.eq_active[m.equality(orchard.apples[0].weld).id] = 0  # off its stem: only the cup holds it
    holders = [ArmHolder(orchard, k, data.qpos[ArmHolder(orchard, k).qadr].copy()) for k in range(2)]
    body = m.body(orchard.apples[0].body).id
    tree = m.body_treeid[body]
    for _ in range(300):  # hold still ...
        for h in holders:
            h.apply(data)
        mujoco.mj_step(m, data)
    ready = 0
    for _ in range(5000):  # ... until the apple has been still long enough to sleep (kept awake by the arm only)
        for h in holders:
            h.apply(data)
        mujoco.mj_step(m, data)
        ready = ready + 1 if data.tree_asleep[tree] == -1 else 0
        if ready >= 2:
            break
    assert ready >= 2
    bits, cup._bits = cup._bits, (0, 0)  # after the release the apple hangs clear of the lip (no contact with the arm)
    z0 = data.xpos[body][2]
    try:
        cup.set_vacuum(data, False)
        for _ in range(100):  # 0.1 s
            for h in holders:
                h.apply(data)
            mujoco.mj_step(m, data)
    finally:
        m.geom_contype[cup.cup_geom], m.geom_conaffinity[cup.cup_geom] = bits  # the module's scene, as it was
    assert z0 - data.xpos[body][2] > 0.03  # free fall: 4.9 cm (without the fix: 2e-8 m, asleep in the air)


def test_arm_arm_clearance_equals_the_all_pairs_scan(orchard):
    """The bounding-sphere prefilter drops only pairs mj_geomDistance would call far: the same closest distance."""
    m = orchard.model
    mon = CollisionMonitor(orchard)
    rng = np.random.default_rng(3)
    fromto, near = np.zeros(6), 0
    for trial in range(60):
        data = orchard.make_data()
        for k, q1 in ((0, np.pi), (1, 0.0)):  # reaching toward each other, give or take 0.8 rad a joint
            for i, q in enumerate(np.r_[q1, np.zeros(5)] + rng.uniform(-0.8, 0.8, 6)):
                data.qpos[m.joint(orchard.arms[k].joint(i)).qposadr[0]] = q
        mujoco.mj_forward(m, data)
        mon.min_arm_arm = float("inf")
        mon.update(data, float(trial))
        full = min(
            mujoco.mj_geomDistance(m, data, int(a), int(b), 0.05, fromto)
            for a in mon.arm_geoms[0]
            for b in mon.arm_geoms[1]
        )
        assert mon.min_arm_arm == full
        near += full < 0.05
    assert 5 <= near < 60  # the draw brought the arms within range often enough to mean something


def _drop_into_bin(orchard, data, apple, dx, dz=0.10):
    """Take the apple off its stem and put it ``dz`` above the bin floor, ``dx`` along the bin [m]."""
    m = orchard.model
    data.eq_active[m.equality(orchard.apples[apple].weld).id] = 0
    b = orchard.bin
    T = orchard_T_world_mobile(orchard, data)
    p_mb = np.array([b.centre[0] + dx, b.centre[1], b.centre[2] + dz])
    adr = m.joint(f"{orchard.apples[apple].body}_free").qposadr[0]
    data.qpos[adr : adr + 3] = T[:3, :3] @ p_mb + T[:3, 3]
    data.qvel[m.joint(f"{orchard.apples[apple].body}_free").dofadr[0] :][:6] = 0.0
    mujoco.mj_forward(m, data)


def orchard_T_world_mobile(orchard, data):
    b = data.body(orchard.base_body)
    return np.block([[b.xmat.reshape(3, 3), b.xpos[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])


def test_the_bin_store_takes_resting_apples_out_of_the_dynamics_and_carries_them(orchard):
    from harvestvs.sim.bin_store import BinStore
    from harvestvs.sim.scene import PARK_Z

    m = orchard.model
    data = orchard.make_data()
    store = BinStore(orchard)
    loose = np.zeros(len(orchard.apples), bool)
    for apple, dx in ((0, -0.2), (1, 0.2)):
        _drop_into_bin(orchard, data, apple, dx)
        loose[apple] = True
    stored: list[int] = []
    for k in range(1500):
        mujoco.mj_step(m, data)
        if k % 10 == 0:
            stored += store.update(data, data.time, loose)
    assert sorted(stored) == [0, 1]
    T_w_mb = orchard_T_world_mobile(orchard, data)
    for i in (0, 1):
        body = data.body(orchard.apples[i].body)
        assert body.xpos[2] < PARK_Z + 0.5  # the apple itself is parked below the ground ...
        tree = m.body_treeid[body.id]
        assert data.tree_asleep[tree] >= 0  # ... and asleep (no dofs, no contacts)
        p_mb = np.linalg.solve(T_w_mb, np.r_[store.position(i, data), 1.0])[:3]
        assert orchard.bin.contains(p_mb)  # its stand-in lies in the bin
    assert data.ncon == 0
    # the base drives 0.6 m along the row: the stand-ins ride with it, fixed in the bin
    before = {i: np.linalg.solve(T_w_mb, np.r_[store.position(i, data), 1.0])[:3] for i in (0, 1)}
    act = m.actuator(f"{orchard.base_joints[0]}_servo").id
    x0 = float(data.qpos[m.joint(orchard.base_joints[0]).qposadr[0]])
    for k in range(3000):
        data.ctrl[act] = x0 + 0.6 * min(1.0, k / 2000)
        store.follow(data)
        mujoco.mj_step(m, data)
    store.follow(data)
    T_w_mb2 = orchard_T_world_mobile(orchard, data)
    assert T_w_mb2[0, 3] - T_w_mb[0, 3] > 0.5
    for i in (0, 1):
        after = np.linalg.solve(T_w_mb2, np.r_[store.position(i, data), 1.0])[:3]
        np.testing.assert_allclose(after, before[i], atol=2e-3)  # one physics step of base travel at most
    # what falls on a stored apple lands on it, not through it: the two bulk ellipsoids touch, one not sinking into the other
    twin_bulk = int(np.flatnonzero((m.geom_bodyid == m.body(f"{orchard.apples[0].body}_binned").id)
                                   & (m.geom_contype == 16))[0])  # fmt: skip
    bulk2 = m.geom(f"{orchard.apples[2].body}_bulk").id
    _drop_into_bin(orchard, data, 2, float(before[0][0] - orchard.bin.centre[0]), dz=0.25)
    touched, deepest = False, 0.0
    for _ in range(800):
        store.follow(data)
        mujoco.mj_step(m, data)
        for j in range(data.ncon):
            if {int(data.contact.geom[j, 0]), int(data.contact.geom[j, 1])} == {twin_bulk, bulk2}:
                touched, deepest = True, min(deepest, float(data.contact.dist[j]))
    assert touched and deepest > -0.5 * orchard.apples[2].shape.radius  # a soft impact, not through it


def test_before_the_base_drives_off_every_loose_apple_in_the_bin_is_stored(orchard):
    """``BinStore.secure``: an apple still falling into the bin is stored (at rest or not); one that is not in
    the bin, or not loose, is not."""
    from harvestvs.sim.bin_store import BinStore

    m = orchard.model
    data = orchard.make_data()
    store = BinStore(orchard)
    _drop_into_bin(orchard, data, 0, 0.0, dz=0.15)
    for _ in range(40):  # 40 ms: still falling
        mujoco.mj_step(m, data)
    assert np.linalg.norm(data.body(orchard.apples[0].body).cvel[3:]) > 0.1
    assert store.update(data, data.time, np.eye(len(orchard.apples), dtype=bool)[0]) == []  # not at rest
    loose = np.zeros(len(orchard.apples), bool)
    loose[[0, 1]] = True  # apple 1 is loose but hangs on its tree, far from the bin
    assert store.secure(data, loose) == [0]
    assert 0 in store.stored and 1 not in store.stored
    assert store.secure(data, loose) == []  # once


def test_the_bin_store_needs_a_bin():
    from harvestvs.sim.bin_store import BinStore

    with pytest.raises(ValueError, match="no bin"):
        BinStore(build_orchard(SceneConfig(n_trees=1, apples_per_tree=2)))
