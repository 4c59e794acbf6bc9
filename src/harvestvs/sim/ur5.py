"""The UR5 as MuJoCo bodies, built with :class:`mujoco.MjSpec` from :mod:`harvestvs.robot.params`.

Body i's frame is DH frame i-1 rotated by q_i (joint about body z); its child sits at the fixed
DH part of link i. Geometry approximates the UR5's housings and tubes with cylinders and
capsules (light grey aluminium, blue joint caps) so it collides and reads like a UR5 in renders.
Actuators are torque motors at the UR5 ratings; a ``flange`` site marks DH frame 6.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from harvestvs.robot.params import UR5, UR5Params
from harvestvs.transforms import Array, quat_from_R

GREY = (0.78, 0.79, 0.80, 1.0)
BLUE = (0.16, 0.42, 0.72, 1.0)
DARK = (0.15, 0.15, 0.17, 1.0)


# collision bits of the scene: 1 world, 2 arm, 4 apple, 8 mobile base. Arms touch the world and apples,
# never themselves or the base they stand on.
ARM_CONTYPE, ARM_CONAFFINITY = 2, 1 | 4


@dataclass(frozen=True)
class ArmNames:
    """Names of one arm's elements inside a scene (prefix + local name)."""

    prefix: str

    def joint(self, i: int) -> str:
        return f"{self.prefix}joint{i + 1}"

    def actuator(self, i: int) -> str:
        return f"{self.prefix}motor{i + 1}"

    def body(self, i: int) -> str:
        return f"{self.prefix}link{i + 1}"

    @property
    def flange(self) -> str:
        return f"{self.prefix}flange"

    @property
    def base(self) -> str:
        return f"{self.prefix}base"

    @property
    def joints(self) -> list[str]:
        return [self.joint(i) for i in range(6)]

    @property
    def actuators(self) -> list[str]:
        return [self.actuator(i) for i in range(6)]


def _cyl(body: mujoco.MjsBody, p0: Array, p1: Array, r: float, rgba: tuple[float, ...], collide: bool = True) -> None:
    g = body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        fromto=np.r_[p0, p1],
        size=[r, 0, 0],
        rgba=list(rgba),
    )
    g.contype, g.conaffinity = (ARM_CONTYPE, ARM_CONAFFINITY) if collide else (0, 0)
    g.mass = 0.0  # explicit inertial below; geoms carry no mass
    g.density = 0.0


def _housing(body: mujoco.MjsBody, c: Array, axis: Array, r: float, half: float) -> None:
    """Joint housing: grey cylinder with blue end caps, centred at ``c`` along ``axis``."""
    axis = np.asarray(axis, float)
    _cyl(body, c - half * axis, c + half * axis, r, GREY)
    _cyl(body, c + half * axis, c + (half + 0.004) * axis, r * 0.92, BLUE, collide=False)
    _cyl(body, c - (half + 0.004) * axis, c - half * axis, r * 0.92, BLUE, collide=False)


def _set_inertial(body: mujoco.MjsBody, mass: float, com: Array, inertia: Array) -> None:
    evals, evecs = np.linalg.eigh(inertia)
    if np.linalg.det(evecs) < 0:
        evecs[:, 0] *= -1
    body.explicitinertial = True
    body.mass = mass
    body.ipos = com
    body.iquat = quat_from_R(evecs)
    body.inertia = evals


def add_ur5(
    parent: mujoco.MjsBody,
    spec: mujoco.MjSpec,
    prefix: str = "",
    pos: Array = np.zeros(3),
    quat: Array = np.array([1.0, 0.0, 0.0, 0.0]),
    params: UR5Params = UR5,
) -> ArmNames:
    """Attach a torque-controlled UR5 to ``parent`` at ``pos``/``quat``; returns its element names.

    ``qpos0`` is the DH zero; set initial configurations on ``MjData`` (or a keyframe).
    """
    names = ArmNames(prefix)
    base = parent.add_body(name=names.base, pos=list(pos), quat=list(quat))
    base.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER, fromto=[0, 0, 0, 0, 0, 0.086], size=[0.075, 0, 0], rgba=list(GREY),
        contype=0, conaffinity=0, mass=0.0, density=0.0,
    )  # fmt: skip
    # geometry of each link in its body frame: (kind, args)
    d, a = params.d, params.a
    z = np.array([0.0, 0.0, 1.0])
    y = np.array([0.0, 1.0, 0.0])
    sh, el = 0.13585, 0.13585 - 0.1197  # UR5 shoulder and elbow offsets along the joint-2 axis [m]
    body = base
    for i in range(params.n_joints):
        T_parent = np.eye(4) if i == 0 else params.dh_fixed(i - 1)
        body = body.add_body(name=names.body(i), pos=T_parent[:3, 3], quat=quat_from_R(T_parent[:3, :3]))
        jnt = body.add_joint(
            name=names.joint(i),
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=np.array([-1.0, 1.0]) * params.position_limit[i] * (180.0 / np.pi if spec.compiler.degree else 1.0),
            armature=params.armature[i],
            damping=params.damping[i],
        )
        jnt.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        Tf = params.dh_fixed(i)
        link = params.links[i]
        R, t = Tf[:3, :3], Tf[:3, 3]
        _set_inertial(body, link.mass, R @ np.asarray(link.com) + t, R @ link.inertia_matrix() @ R.T)
        if i == 0:  # shoulder: vertical base joint housing, then the horizontal shoulder housing
            _cyl(body, np.array([0, 0, 0.03]), np.array([0, 0, d[0]]), 0.06, GREY)
            _housing(body, np.array([0.0, -0.065, d[0]]), -y, 0.06, 0.065)
        elif i == 1:  # upper arm at the shoulder offset
            _housing(body, np.array([0.0, 0.0, sh]), z, 0.06, 0.06)
            _cyl(body, np.array([-0.05, 0, sh]), np.array([a[1] + 0.05, 0, sh]), 0.045, GREY)
            _housing(body, np.array([a[1], 0.0, 0.5 * (sh + el)]), z, 0.05, 0.5 * (sh - el) + 0.03)
        elif i == 2:  # forearm at the elbow offset
            _cyl(body, np.array([-0.04, 0, el]), np.array([a[2] + 0.04, 0, el]), 0.036, GREY)
            _housing(body, np.array([a[2], 0.0, 0.5 * (el + d[3])]), z, 0.042, 0.5 * (d[3] - el) + 0.02)
        elif i == 3:  # wrist 1 housing around joint-4 axis (the parent's z); wrist-2 axis is -y
            _housing(body, np.array([0.0, -0.045, d[3]]), -y, 0.042, 0.05)
        elif i == 4:  # wrist 2 (axis z of this body), wrist-3 axis is +y
            _housing(body, np.array([0.0, 0.0, d[4] - 0.04]), z, 0.042, 0.04)
        else:  # wrist 3 and tool flange
            _cyl(body, np.array([0, 0, d[5] - 0.05]), np.array([0, 0, d[5] - 0.004]), 0.0375, GREY)
            _cyl(body, np.array([0, 0, d[5] - 0.004]), np.array([0, 0, d[5]]), 0.032, DARK, collide=False)
    Tf = params.dh_fixed(params.n_joints - 1)
    body.add_site(name=names.flange, pos=Tf[:3, 3], quat=quat_from_R(Tf[:3, :3]), size=[0.005, 0, 0])
    for i in range(params.n_joints):
        act = spec.add_actuator(name=names.actuator(i), target=names.joint(i), trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-params.torque_limit[i], params.torque_limit[i]]
    return names


def flange_body_name(names: ArmNames) -> str:
    """The body that carries the flange site (wrist 3)."""
    return names.body(5)


def build_arm_spec(
    params: UR5Params = UR5, timestep: float = 1e-3, contacts: bool = False
) -> tuple[mujoco.MjSpec, ArmNames]:
    """A spec with one UR5 fixed at the world origin (for tests, identification and benchmarks)."""
    spec = mujoco.MjSpec()
    spec.modelname = "ur5"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if not contacts:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    names = add_ur5(spec.worldbody, spec, params=params)
    return spec, names
