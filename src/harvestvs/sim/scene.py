"""The SNAP orchard digital twin (paper section IV) as a MuJoCo model built with ``MjSpec``.

Layout (world frame, z up): a tree row along x at y = 0 (trunks, trellis wires, branches,
apples); a wheeled mobile base in the aisle at ``base_xy`` with slide/yaw joints driven by
stiff position actuators; two UR5 arms on a column of the base, each with an eye-in-hand RGB-D
camera beside its flange; a metal stand on the base with the fixed RGB-D camera; an overview
camera. Apple ``i`` hangs from a mocap anchor (its twig, drivable) through a two-segment stem
of spring-damped hinges, held to the stem tip by a weld that :mod:`harvestvs.sim.apples`
releases when pulled harder than ``detach_force``. Each apple has three marker sites ``apple{i}_feat{j}`` (the
paper's feature points), drawn as coloured dots only when ``build_orchard(..., markers=True)``: a run whose features
are the plain apple's (``sensor.features = "apple"``) renders plain apples.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from harvestvs.camera import Intrinsics, RGBDCamera
from harvestvs.perception.markers import MARKERS
from harvestvs.robot.ik import solve_ik
from harvestvs.robot.params import UR5
from harvestvs.robot.tool import SUCTION_CUP
from harvestvs.sim.apple_mesh import AppleShape, apple_mesh
from harvestvs.sim.config import ARM_PREFIXES, SceneConfig
from harvestvs.sim.ur5 import ARM_CONAFFINITY, ARM_CONTYPE, ArmNames, add_ur5
from harvestvs.transforms import Array, inv_T, look_at, make_T, quat_from_R, rot_x, rot_z

WORLD_BITS = (1, 0)
APPLE_BITS = (4, 1 | 2)
"""An apple's mesh touches the wall's structure (1) and the arms and cups (2, and the arms' affinity for 4)."""
BASE_BITS = (8, 0)
BULK_BITS = (16, 8 | 16)
"""An apple's bulk ellipsoid touches the machine (the base and the bin, 8) and the other apples' (16)."""
BULK_GROUP = 5
"""Geom group of the bulk ellipsoids: never drawn, and left out of the fixed camera's line-of-sight rays."""
BINNED_BITS = (16, 0)
"""The bulk of an apple lying in the bin's store (:mod:`harvestvs.sim.bin_store`): what falls on it lands on it."""
HIDDEN_GROUP = 3
"""Geom group of what is not drawn (a parked stand-in, a parked apple): a renderer still spends time on a geom it
draws out of sight."""
PARK_Z = -3.0
"""Height [m] below the ground where the store keeps its stand-ins unused and the apples it took out of the dynamics."""
MARKER_RGBA = tuple((*m.rgb, 1.0) for m in MARKERS)
MARKER_RADIUS = MARKERS[0].radius_m
FIXED_CAM = "fixed_cam"
TARGET_APPLE = 0
"""The apple the scene places at ``SceneConfig.target_apple_pos`` (a tracking run's target)."""
OVERVIEW_CAM = "overview"
CHASE_CAM = "chase_cam"
"""Rides on the mobile base behind the arms (harvest videos follow the base along the row)."""
R_MJ_CV = rot_x(np.pi)
"""MuJoCo cameras look along -z with y up; the optical (CV) frame looks along +z with y down."""


@dataclass(frozen=True)
class AppleInfo:
    """Names and shape of one apple. ``features`` are the three marker site names."""

    index: int
    body: str
    anchor: str
    weld: str
    features: tuple[str, str, str]
    shape: AppleShape
    rest_pos: tuple[float, ...]


@dataclass(frozen=True)
class BinInfo:
    """The fruit bin across the front of the mobile base (toward the row, below the arms): inner box centre
    ``centre`` and half extents ``half`` [m, base frame] (``centre[2]`` is the floor's top, ``2 half[2]`` the
    wall height above it)."""

    centre: tuple[float, float, float] = (0.0, 0.52, 0.40)
    half: tuple[float, float, float] = (0.55, 0.09, 0.12)

    def contains(self, p_base: Array, margin: float = 0.0) -> bool:
        """Whether the point ``p_base`` [m, base frame] lies inside the bin (walls shrunk by ``margin``)."""
        d = np.asarray(p_base, float) - np.asarray(self.centre)
        h = np.asarray(self.half) - margin
        return bool(abs(d[0]) <= h[0] and abs(d[1]) <= h[1] and -0.01 <= d[2] <= 2 * h[2])


@dataclass(frozen=True)
class CameraInfo:
    """A rendered camera: MuJoCo name, the body it rides on, and its true model.

    ``model.T_parent_cam`` is the optical frame in the mount frame: the flange (DH frame 6) for
    eye-in-hand cameras, the mobile-base body for the fixed camera, the world for the overview.
    """

    name: str
    mount: str
    model: RGBDCamera


@dataclass
class Orchard:
    """A compiled orchard: the config it came from, the spec, the model, and the names in it."""

    config: SceneConfig
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    arms: tuple[ArmNames, ArmNames]
    apples: tuple[AppleInfo, ...]
    cameras: dict[str, CameraInfo]
    q0: tuple[Array, Array]
    cups: tuple[str, str] | None = None
    """Suction-cup geom of each arm (``end_effector = "suction_cup"``), else None."""
    bin: BinInfo | None = None
    base_joints: tuple[str, str, str] = ("base_x", "base_y", "base_yaw")
    base_body: str = "mobile_base"

    def camera(self, name: str) -> CameraInfo:
        """Camera by name, with a clear error listing the valid names."""
        if name not in self.cameras:
            raise KeyError(f"unknown camera {name!r}; this scene has {sorted(self.cameras)}")
        return self.cameras[name]

    def make_data(self) -> mujoco.MjData:
        """MjData at the initial state: arms at ``q0``, base at its nominal pose, apples at rest."""
        data = mujoco.MjData(self.model)
        for arm, q in zip(self.arms, self.q0, strict=True):
            for i, jn in enumerate(arm.joints):
                data.qpos[self.model.joint(jn).qposadr[0]] = q[i]
        mujoco.mj_forward(self.model, data)
        return data

    def cup_weld(self, arm: int, apple: int) -> str:
        """Name of the (initially inactive) weld that holds ``apple`` on ``arm``'s suction cup."""
        return f"{ARM_PREFIXES[arm]}cup_{self.apples[apple].body}"

    def T_world_base(self, data: mujoco.MjData, arm: int) -> Array:
        """Pose of an arm's base (DH frame 0) in the world."""
        b = data.body(self.arms[arm].base)
        return make_T(b.xmat.reshape(3, 3), b.xpos)


def _materials(spec: mujoco.MjSpec) -> None:
    sky = spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                           rgb1=[0.55, 0.72, 0.92], rgb2=[0.95, 0.97, 1.0], width=256, height=256)  # fmt: skip
    del sky
    grass = spec.add_texture(name="grass", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                             rgb1=[0.30, 0.45, 0.20], rgb2=[0.26, 0.40, 0.17], width=256, height=256)  # fmt: skip
    mat = spec.add_material(name="grass", texrepeat=[8, 8])
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = grass.name
    spec.add_material(name="bark", rgba=[0.36, 0.25, 0.16, 1.0])
    spec.add_material(name="wire", rgba=[0.6, 0.6, 0.62, 1.0], specular=0.8)
    spec.add_material(name="steel", rgba=[0.55, 0.57, 0.6, 1.0], specular=0.6)
    spec.add_material(name="chassis", rgba=[0.85, 0.45, 0.1, 1.0])
    spec.add_material(name="rubber", rgba=[0.08, 0.08, 0.08, 1.0])
    spec.add_material(name="leaf", rgba=[0.18, 0.45, 0.15, 1.0])


def _geom(body: mujoco.MjsBody, bits: tuple[int, int], **kw: object) -> mujoco.MjsGeom:
    g = body.add_geom(**kw)
    g.contype, g.conaffinity = bits
    return g


def _cam_quat(R_parent_cv: Array) -> Array:
    return quat_from_R(R_parent_cv @ R_MJ_CV)


def _add_camera(body: mujoco.MjsBody, name: str, T_parent_cv: Array, intr: Intrinsics) -> None:
    """A MuJoCo camera with the project's intrinsics (principal point via MuJoCo's offset convention)."""
    cam = body.add_camera(name=name, pos=T_parent_cv[:3, 3], quat=_cam_quat(T_parent_cv[:3, :3]))
    pitch = 3e-6  # arbitrary pixel pitch [m]; only focal_pixel and principal_pixel matter
    cam.resolution = [intr.width, intr.height]
    cam.sensor_size = [intr.width * pitch, intr.height * pitch]
    cam.focal_pixel = [intr.fu, intr.fv]
    cam.principal_pixel = [intr.width / 2.0 - intr.u0, intr.height / 2.0 - intr.v0]


def _segment_distance(p: Array, a: Array, b: Array) -> float:
    """Distance [m] from point ``p`` to the segment ``a``-``b``."""
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - p))


Segment = tuple[Array, Array, float]


def _fruit_wall(
    spec: mujoco.MjSpec, cfg: SceneConfig, rng: np.random.Generator
) -> tuple[list[tuple[Array, Array]], list[Segment]]:
    """Trunks, posts, wires and branches; returns candidate hang points with their twig directions, and
    every colliding capsule as ``(a, b, radius)`` so apples can be placed clear of them."""
    wb = spec.worldbody
    target = np.asarray(cfg.target_apple_pos, dtype=float)
    xs = (np.arange(cfg.n_trees) - (cfg.n_trees - 1) / 2.0) * cfg.tree_spacing
    half = 0.5 * cfg.tree_spacing * cfg.n_trees
    obstacles: list[Segment] = []
    for k, h in enumerate(cfg.wire_heights):
        _geom(wb, WORLD_BITS, name=f"wire{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
              fromto=[-half, 0.02, h, half, 0.02, h], size=[0.002, 0, 0], material="wire")  # fmt: skip
        obstacles.append((np.array([-half, 0.02, h]), np.array([half, 0.02, h]), 0.002))
    for k, x in enumerate((-half, half)):
        _geom(wb, WORLD_BITS, name=f"post{k}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[x, 0.02, 0.5 * cfg.tree_height],
              size=[0.03, 0.03, 0.5 * cfg.tree_height], material="steel")  # fmt: skip
    hangs: list[tuple[Array, Array]] = []
    z_lo, z_hi = cfg.branch_heights or (0.7, cfg.tree_height - 0.3)
    n_branch = 0
    for i_tree, x in enumerate(xs):
        x = float(x + rng.uniform(-0.05, 0.05))
        _geom(wb, WORLD_BITS, name=f"trunk{i_tree}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
              fromto=[x, 0, 0, x, 0, cfg.tree_height], size=[0.045, 0, 0], material="bark")  # fmt: skip
        obstacles.append((np.array([x, 0.0, 0.0]), np.array([x, 0.0, cfg.tree_height]), 0.045))
        for _ in range(cfg.branches_per_tree):
            for _try in range(20):  # keep the target apple's surroundings clear
                z = rng.uniform(z_lo, z_hi)
                side = rng.choice([-1.0, 1.0])
                length = rng.uniform(0.25, 0.42)
                tip = np.array([x + side * length, rng.uniform(-0.12, 0.02), z + rng.uniform(-0.1, 0.15)])
                root = np.array([x, 0.0, z])
                if _segment_distance(target, root, tip) > cfg.target_clearance:
                    break
            else:
                continue
            _geom(wb, WORLD_BITS, name=f"branch{n_branch}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                  fromto=np.r_[root, tip], size=[0.012, 0, 0], material="bark")  # fmt: skip
            n_branch += 1
            obstacles.append((root, tip, 0.012))
            for s in np.linspace(0.3, 0.95, 4):
                leaf_c = root + s * (tip - root) + rng.normal(0, 0.03, 3)
                _geom(wb, (0, 0), type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, pos=leaf_c, size=[0.035, 0.012, 0.02],
                      quat=quat_from_R(rot_z(rng.uniform(0, np.pi))), material="leaf")  # fmt: skip
            for s in rng.uniform(0.35, 0.95, 3):
                hangs.append((root + s * (tip - root), tip - root))
    return hangs, obstacles


def _add_apple(
    spec: mujoco.MjSpec, cfg: SceneConfig, i: int, centre: Array, rng: np.random.Generator, markers: bool = True
) -> AppleInfo:
    """Anchor (mocap twig) -> 2 stem segments (2 hinges each) -> apple (free body, welded to the stem tip)."""
    shape = AppleShape.random(rng, cfg.apple_radius, cfg.apple_radius_std)
    top = shape.surface_point(0.0, 0.0)[2]
    seg = 0.5 * cfg.stem_length
    anchor_pos = centre + np.array([0.0, 0.0, top + cfg.stem_length])
    name = f"apple{i}"
    anchor = spec.worldbody.add_body(name=f"{name}_anchor", pos=anchor_pos, mocap=True)
    _geom(anchor, (0, 0), type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, 0.02], size=[0.004, 0, 0],
          material="bark")  # fmt: skip
    parent = anchor
    for k in range(2):
        stem = parent.add_body(name=f"{name}_stem{k}", pos=[0, 0, 0] if k == 0 else [0, 0, -seg])
        for ax, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            stem.add_joint(name=f"{name}_stem{k}_{ax}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
                           stiffness=cfg.stem_stiffness, damping=cfg.stem_damping, armature=1e-5)  # fmt: skip
        _geom(stem, (0, 0), type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 0, 0, -seg], size=[0.0015, 0, 0],
              rgba=[0.35, 0.28, 0.12, 1], mass=0.0005)  # fmt: skip
        parent = stem
    tip = parent.add_body(name=f"{name}_stemtip", pos=[0, 0, -seg])
    tip.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.001, 0, 0], mass=0.0002, contype=0, conaffinity=0, group=3)
    verts, faces = apple_mesh(shape)
    spec.add_mesh(name=f"{name}_mesh", uservert=verts.ravel().tolist(), userface=faces.ravel().tolist())
    yaw = float(rng.uniform(-0.2, 0.2))
    apple = spec.worldbody.add_body(name=name, pos=centre, quat=quat_from_R(rot_z(yaw)))
    apple.add_freejoint(name=f"{name}_free")
    red = np.array([0.72, 0.06, 0.05]) + rng.uniform(-0.08, 0.12) * np.array([1.0, 2.5, 0.3])
    volume = 4.0 / 3.0 * np.pi * shape.radius**3 * shape.height_ratio
    g = _geom(apple, APPLE_BITS, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh",
              rgba=[*np.clip(red, 0, 1), 1.0], mass=cfg.apple_mass_per_volume * volume)  # fmt: skip
    g.friction = [0.8, 0.01, 0.001]
    # apple-apple and apple-machine (bin) contacts on an ellipsoid of the apple's size: one contact per pair where the
    # mesh's convex hull makes up to four, in an island with the arms (a bin's pile cannot sleep) - the physics of a
    # full bin was 1.4 ms a step on the mesh (docs/DECISIONS.md)
    bulk = _geom(apple, BULK_BITS, name=f"{name}_bulk", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, mass=0.0,
                 size=[shape.radius, shape.radius, shape.height_ratio * shape.radius], rgba=[0, 0, 0, 0],
                 group=BULK_GROUP)  # fmt: skip
    bulk.friction = [0.8, 0.01, 0.001]
    # three markers 45 deg off the axis facing the aisle (-y), at azimuths 90, 210, 330 deg about it
    n = rot_z(-yaw) @ np.array([0.0, -1.0, 0.0])
    e1 = np.array([0.0, 0.0, 1.0])
    e2 = np.cross(n, e1)
    feats, marks = [], []
    for j, az in enumerate(np.deg2rad([90.0, 210.0, 330.0])):
        direction = np.cos(np.pi / 4) * n + np.sin(np.pi / 4) * (np.cos(az) * e1 + np.sin(az) * e2)
        p = direction * (shape.radius_along(direction) + 0.4 * MARKER_RADIUS)
        site = f"{name}_feat{j}"
        apple.add_site(name=site, pos=p, size=[0.001, 0, 0], rgba=[0, 0, 0, 0], group=4)
        if markers:
            apple.add_geom(name=f"{site}_marker", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=p, size=[MARKER_RADIUS, 0, 0],
                           rgba=list(MARKER_RGBA[j]), contype=0, conaffinity=0, mass=0.0)  # fmt: skip
        feats.append(site)
        marks.append(p)
    if cfg.bin:  # its stand-in in the bin's store (sim.bin_store): the same look, static, parked below the ground
        twin = spec.worldbody.add_body(name=f"{name}_binned", pos=[0.2 * i, 0.0, PARK_Z], mocap=True)
        twin.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh", rgba=[*np.clip(red, 0, 1), 1.0],
                      contype=0, conaffinity=0, mass=0.0, group=HIDDEN_GROUP)  # fmt: skip
        for j, pos in enumerate(marks if markers else []):
            twin.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=pos, size=[MARKER_RADIUS, 0, 0], group=HIDDEN_GROUP,
                          rgba=list(MARKER_RGBA[j]), contype=0, conaffinity=0, mass=0.0)  # fmt: skip
        _geom(twin, BINNED_BITS, type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, mass=0.0, size=bulk.size, rgba=[0, 0, 0, 0],
              group=BULK_GROUP).friction = bulk.friction  # fmt: skip
        park = spec.add_equality(name=f"{name}_park", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                                 name1="world", name2=name, active=False)  # fmt: skip
        park.data = np.r_[np.zeros(10), 1.0, 0.0]  # torque scale 1; the pose is set when the store parks it
    weld = f"{name}_weld"
    eq = spec.add_equality(name=weld, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                           name1=f"{name}_stemtip", name2=name, solref=[0.005, 1.0])  # fmt: skip
    # anchor at the origin, relative pose taken at qpos0 (zero quaternion), torque scale 1
    data = np.zeros(len(eq.data))
    data[10] = 1.0
    eq.data = data
    return AppleInfo(i, name, anchor.name, weld, (feats[0], feats[1], feats[2]), shape, tuple(float(c) for c in centre))


def _mobile_base(spec: mujoco.MjSpec, cfg: SceneConfig) -> tuple[mujoco.MjsBody, list[Array]]:
    """Chassis with visual wheels, a column for the arms and the camera stand; returns arm mount poses."""
    base = spec.worldbody.add_body(name="mobile_base", pos=[cfg.base_xy[0], cfg.base_xy[1], 0.0],
                                   quat=quat_from_R(rot_z(cfg.base_yaw)))  # fmt: skip
    base.add_joint(name="base_x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0], damping=50.0)
    base.add_joint(name="base_y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0], damping=50.0)
    base.add_joint(name="base_yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], damping=50.0)
    _geom(base, BASE_BITS, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, 0.32], size=[0.7, 0.4, 0.14], material="chassis",
          mass=250.0)  # fmt: skip
    for sx in (-0.5, 0.5):
        for sy in (-0.42, 0.42):
            _geom(base, (0, 0), type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[sx, sy, 0.18], size=[0.18, 0.04, 0],
                  quat=quat_from_R(rot_x(np.pi / 2)), material="rubber", mass=0.0)  # fmt: skip
    h = cfg.arm_mount_height
    _geom(base, BASE_BITS, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0.15, 0.46 + 0.5 * (h - 0.46)],
          size=[0.5 * cfg.arm_spacing + 0.1, 0.1, 0.5 * (h - 0.46)], material="steel", mass=20.0)  # fmt: skip
    # metal stand for the fixed camera
    sy = cfg.fixed_cam_offset_y
    _geom(base, BASE_BITS, type=mujoco.mjtGeom.mjGEOM_CYLINDER, fromto=[0, sy, 0.46, 0, sy, cfg.fixed_cam_height + 0.03],
          size=[0.02, 0, 0], material="steel", mass=3.0)  # fmt: skip
    for i, act in enumerate(("base_x", "base_y", "base_yaw")):
        a = spec.add_actuator(name=f"{act}_servo", target=act, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=2e5 if i < 2 else 1e5, kv=2e4 if i < 2 else 1e4)
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    mounts = [make_T(np.eye(3), np.array([sx * 0.5 * cfg.arm_spacing, 0.15, h])) for sx in (-1.0, 1.0)]
    return base, mounts


def _bin(base: mujoco.MjsBody, info: BinInfo) -> None:
    """Floor and four walls of the fruit bin (base collision bits: apples land in it, arms pass over it)."""
    c, h, w = np.asarray(info.centre), np.asarray(info.half), 0.008
    walls = (
        ("floor", c + np.array([0, 0, -w]), [h[0] + w, h[1] + w, w]),
        ("bracket", c + np.array([0, -h[1] - 0.05, -0.03]), [0.1, 0.05, 0.02]),
        ("wall_xm", c + np.array([-h[0] - w, 0, h[2]]), [w, h[1] + w, h[2]]),
        ("wall_xp", c + np.array([h[0] + w, 0, h[2]]), [w, h[1] + w, h[2]]),
        ("wall_ym", c + np.array([0, -h[1] - w, h[2]]), [h[0] + w, w, h[2]]),
        ("wall_yp", c + np.array([0, h[1] + w, h[2]]), [h[0] + w, w, h[2]]),
    )
    for name, pos, size in walls:
        g = _geom(base, BASE_BITS, name=f"bin_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
                  rgba=[0.2, 0.35, 0.6, 1.0], mass=0.0)  # fmt: skip
        g.friction = [1.0, 0.01, 0.001]


def _suction_cup(wrist3: mujoco.MjsBody, prefix: str, T_body_flange: Array) -> str:
    """A cylinder along the flange z, colliding like the arm; returns its geom name."""
    p0 = T_body_flange[:3, 3]
    axis = T_body_flange[:3, 2]
    name = f"{prefix}cup"
    g = wrist3.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CYLINDER, fromto=np.r_[p0, p0 + SUCTION_CUP.length * axis],
                        size=[SUCTION_CUP.radius, 0, 0], rgba=[0.1, 0.1, 0.1, 1.0], mass=0.0)  # fmt: skip
    g.contype, g.conaffinity = ARM_CONTYPE, ARM_CONAFFINITY
    g.friction = [1.0, 0.01, 0.001]
    return name


def _aim_arm(T_world_armbase: Array, cam_T_e_c: Array, target: Array, distance: float, seed_q: Array) -> Array:
    """IK for an arm so its eye-in-hand optical axis looks at ``target`` [world] from ``distance``."""
    T_armbase_world = inv_T(T_world_armbase)
    tgt = T_armbase_world[:3, :3] @ target + T_armbase_world[:3, 3]
    base_to_tgt = tgt / np.linalg.norm(tgt)
    view_dir = np.array([base_to_tgt[0], base_to_tgt[1], 0.0])
    view_dir /= np.linalg.norm(view_dir)
    eye = tgt - distance * view_dir
    R = look_at(eye, tgt, up=np.array([0.0, 0.0, 1.0]))
    T_b_c = make_T(R, eye)
    best = (seed_q, np.inf)
    for shoulder in (-2.0, -1.2, -2.6):
        for elbow in (1.8, 1.2, 2.4):
            seed = np.array([seed_q[0], shoulder, elbow, seed_q[3], seed_q[4], seed_q[5]])
            q, err = solve_ik(T_b_c, seed, T_e_tool=cam_T_e_c)
            if err < best[1]:
                best = (q, err)
            if err < 1e-9:
                break
        if best[1] < 1e-9:
            break
    q, err = best
    if err > 1e-6:
        raise ValueError(
            f"cannot aim the eye-in-hand camera at {target.tolist()} from {distance} m (IK residual {err:.3g})"
        )
    return q


def build_orchard(config: SceneConfig | None = None, markers: bool = True) -> Orchard:
    """Build and compile the orchard for ``config`` (deterministic for ``config.seed``); ``markers``: draw the three
    feature markers on every apple (the sites exist either way)."""
    cfg = config or SceneConfig()
    rng = np.random.default_rng(cfg.layout_seed)
    spec = mujoco.MjSpec()
    spec.modelname = f"snap_orchard_seed{cfg.layout_seed}"
    spec.compiler.degree = False
    spec.option.timestep = cfg.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    if cfg.sleep:
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    spec.visual.global_.offwidth = max(1280, cfg.overview_resolution[0])
    spec.visual.global_.offheight = max(960, cfg.overview_resolution[1])
    spec.visual.map.znear = 0.005
    spec.visual.quality.shadowsize = 2048
    # spheres, capsules and ellipsoids drawn with 12 slices and 8 stacks, not 28 and 16: the software renderer is
    # bound by triangles (a 1280x720 frame of the row 232 -> 154 ms), and a 3.5 mm marker or a 1.5 mm stem shows
    # no facets at these distances
    spec.visual.quality.numslices = 12
    spec.visual.quality.numstacks = 8
    _materials(spec)
    wb = spec.worldbody
    _geom(wb, WORLD_BITS, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[8, 8, 0.1], material="grass")
    wb.add_light(name="sun", pos=[1.0, -3.0, 5.0], dir=[-0.2, 0.5, -1.0], diffuse=[0.8, 0.8, 0.75], castshadow=True,
                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)  # fmt: skip
    wb.add_light(name="fill", pos=[0.0, -2.0, 3.0], dir=[0, 0.3, -1.0], diffuse=[0.35, 0.35, 0.35], castshadow=False)

    hangs, obstacles = _fruit_wall(spec, cfg, rng)
    target = np.asarray(cfg.target_apple_pos, dtype=float)
    apples = [_add_apple(spec, cfg, 0, target, rng, markers)]
    order = rng.permutation(len(hangs))
    placed = [target]
    for k in order:
        if len(apples) >= cfg.n_trees * cfg.apples_per_tree:
            break
        p, _ = hangs[k]
        centre = p - np.array([0.0, 0.0, cfg.stem_length + 0.9 * cfg.apple_radius + 0.01])
        if min(np.linalg.norm(centre - q) for q in placed) < 3.2 * cfg.apple_radius:
            continue
        if np.linalg.norm(centre - target) < cfg.target_clearance:
            continue
        clear = 1.3 * cfg.apple_radius + 0.005  # hangs free: no wire, trunk or branch touches it at rest
        if any(_segment_distance(centre, a, b) < clear + r for a, b, r in obstacles):
            continue
        placed.append(centre)
        apples.append(_add_apple(spec, cfg, len(apples), centre, rng, markers))

    base, mounts = _mobile_base(spec, cfg)
    # the optical axis along the flange z, pitched about the camera's x toward the tool axis by eih_pitch_deg
    eih_T = make_T(rot_x(-np.deg2rad(cfg.eih_pitch_deg)), np.asarray(cfg.eih_offset))
    arms = []
    cups: list[str] = []
    for prefix, T_mount in zip(ARM_PREFIXES, mounts, strict=True):
        names = add_ur5(base, spec, prefix=prefix, pos=T_mount[:3, 3], quat=quat_from_R(T_mount[:3, :3]))
        wrist3 = spec.body(names.body(5))
        T_body_flange = UR5.dh_fixed(5)
        housing = T_body_flange @ eih_T @ make_T(np.eye(3), np.array([0.0, 0.0, -0.012]))
        wrist3.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=housing[:3, 3], quat=quat_from_R(housing[:3, :3]),
                        size=[0.045, 0.0125, 0.0125],
                        rgba=[0.12, 0.12, 0.13, 1], contype=2, conaffinity=1 | 4, mass=0.0)  # fmt: skip
        _add_camera(wrist3, f"{prefix}eih_cam", T_body_flange @ eih_T, cfg.eih_intrinsics)
        if cfg.end_effector == "suction_cup":
            cups.append(_suction_cup(wrist3, prefix, T_body_flange))
            for a in apples:  # one weld per (arm, apple), made only when the cup touches that apple
                eq = spec.add_equality(name=f"{prefix}cup_{a.body}", type=mujoco.mjtEq.mjEQ_WELD,
                                       objtype=mujoco.mjtObj.mjOBJ_BODY, name1=names.body(5), name2=a.body,
                                       solref=[0.02, 1.0], active=False)  # fmt: skip
                d = np.zeros(len(eq.data))
                d[10] = 1.0
                eq.data = d
        arms.append(names)
    bin_info = BinInfo() if cfg.bin else None
    if bin_info is not None:
        _bin(base, bin_info)
    T_world_base = make_T(rot_z(cfg.base_yaw), np.array([cfg.base_xy[0], cfg.base_xy[1], 0.0]))
    eye_b = np.array([0.0, cfg.fixed_cam_offset_y, cfg.fixed_cam_height + 0.06])
    tgt_b = inv_T(T_world_base) @ np.r_[np.asarray(cfg.fixed_cam_target, float), 1.0]
    T_base_fixed = make_T(look_at(eye_b, tgt_b[:3]), eye_b)
    _add_camera(base, FIXED_CAM, T_base_fixed, cfg.fixed_intrinsics)
    _geom(base, BASE_BITS, type=mujoco.mjtGeom.mjGEOM_BOX, pos=eye_b - T_base_fixed[:3, 2] * 0.015,
          quat=_cam_quat(T_base_fixed[:3, :3]), size=[0.045, 0.0125, 0.0125], rgba=[0.12, 0.12, 0.13, 1], mass=0.0)  # fmt: skip
    ow, oh = cfg.overview_resolution
    ov_eye, ov_tgt = np.array([1.9, -2.6, 2.1]), np.array([0.1, -0.45, 1.0])
    over = Intrinsics(fu=0.9 * ow, fv=0.9 * ow, u0=ow / 2, v0=oh / 2, width=ow, height=oh)
    T_world_over = make_T(look_at(ov_eye, ov_tgt), ov_eye)
    _add_camera(wb, OVERVIEW_CAM, T_world_over, over)
    chase = Intrinsics(fu=0.75 * ow, fv=0.75 * ow, u0=ow / 2, v0=oh / 2, width=ow, height=oh)
    ch_eye, ch_tgt = np.array([0.9, -1.5, 1.9]), np.array([0.0, 0.8, 0.95])  # behind the base, over its shoulder
    T_base_chase = make_T(look_at(ch_eye, ch_tgt), ch_eye)
    _add_camera(base, CHASE_CAM, T_base_chase, chase)

    model = spec.compile()
    # initial arm poses
    q0s: list[Array] = []
    seed_q = np.array([np.pi / 2, -2.0, 1.8, -1.4, -np.pi / 2, 0.0])
    for k in range(len(arms)):
        if cfg.arm_q0 is not None:
            q0s.append(np.asarray(cfg.arm_q0, dtype=float))
            continue
        T_wb = T_world_base @ mounts[k]
        # the target arm at the target apple; the other at the wall in front of it
        tgt = target if k == cfg.target_arm else np.array([0.4 if k == 1 else -0.4, -0.05, 1.3])
        q0s.append(_aim_arm(T_wb, eih_T, tgt, cfg.approach_distance, seed_q))
    cams = {
        f"{p}eih_cam": CameraInfo(f"{p}eih_cam", arms[k].flange, RGBDCamera(cfg.eih_intrinsics, 1.0, eih_T))
        for k, p in enumerate(ARM_PREFIXES)
    }
    cams[FIXED_CAM] = CameraInfo(FIXED_CAM, "mobile_base", RGBDCamera(cfg.fixed_intrinsics, 1.0, T_base_fixed))
    cams[OVERVIEW_CAM] = CameraInfo(OVERVIEW_CAM, "world", RGBDCamera(over, 1.0, T_world_over))
    cams[CHASE_CAM] = CameraInfo(CHASE_CAM, "mobile_base", RGBDCamera(chase, 1.0, T_base_chase))
    return Orchard(
        cfg, spec, model, (arms[0], arms[1]), tuple(apples), cams, (q0s[0], q0s[1]),
        (cups[0], cups[1]) if cups else None, bin_info,
    )  # fmt: skip


def camera_pose_world(orchard: Orchard, data: mujoco.MjData, name: str) -> Array:
    """``T_world_cam`` of a camera's optical (CV) frame from the simulation state."""
    cam = data.camera(orchard.camera(name).name)
    return make_T(cam.xmat.reshape(3, 3) @ R_MJ_CV.T, cam.xpos)


def flange_world(orchard: Orchard, data: mujoco.MjData, arm: int) -> Array:
    """``T_world_flange`` from the simulation (site) state."""
    s = data.site(orchard.arms[arm].flange)
    return make_T(s.xmat.reshape(3, 3), s.xpos)


__all__ = ["AppleInfo", "BinInfo", "CameraInfo", "Orchard", "build_orchard", "camera_pose_world", "flange_world"]
