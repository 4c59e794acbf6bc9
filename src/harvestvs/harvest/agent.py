"""One arm's pick cycle as a phase machine (no MuJoCo: it sees joints, frames and the cup's vacuum sensor).

    idle -> view -> approach -> grasp -> pull -> place -> release -> idle
             ^________ retry (missed grasp, lost seal, lost target, no convergence) ____|

- **view**: a joint move that puts the eye-in-hand camera ``view_distance`` in front of the fruit's
  estimated position (from the fixed camera, through the estimated calibration and the planner's correction); a
  retry looks from another side (:func:`retry_views`: a leaf that hid the markers from the front may not from
  above). Not in view: once per attempt the arm looks from ``search_distance`` along the same direction and, seen
  there, aims the view again (:meth:`PickAgent._search`); a fruit found in the other arm's half is handed over;
- **approach**: the visual servo (hybrid or reference controller, its estimator fed by the camera frames)
  along an :class:`~harvestvs.servo.trajectories.ApproachSpiral` from where the fruit is first seen to the
  *grasp image* (:class:`GraspImage`, taught by showing: the fruit on the tool axis at ``approach_depth_mm``; the
  markers' centroid, or the apple's centre with ``features = "apple"``); converged when the RMS image error stays
  below ``approach_tol_px``; four failed approaches in a row restore the servo's estimates;
- **grasp**: vacuum on, a blind move along the tool axis by the taught distance and what the last image's depth
  still differs from the grasp image's, plus
  ``grasp_overshoot``; it stops when the vacuum sensor reports a seal, and misses when the move ends without;
- **pull**: back along the tool axis by ``pull_distance``; the stem let go when the flange follows the pull
  to ``pull_tol`` with the seal held; a lost seal means the stem held harder than the cup;
- **place**: back off ``retreat_distance`` further along the tool axis, then a joint move to the arm's next
  drop pose above the bin (cup down; the drop points are used in turn); **release**: vacuum off.

**Look and move** (``look_and_move=True``, what most commercial harvesters do, the baseline): no image feedback
at all. The view move goes to a *pre-grasp* pose, the cup's lip ``LOOK_AND_MOVE_STANDOFF_M`` in front of the fruit's
estimated front along the approach direction, and the grasp's blind move runs from there (the standoff plus
``grasp_overshoot``); the rest of the cycle is the same.

Adaptation of the visual servo runs in the approach only (frozen elsewhere, the controller kept: its
estimates carry over from fruit to fruit). Every fruit has a time budget; every failure is an event with
a reason, and the machine always returns to idle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.estimation.estimator import Estimator
from harvestvs.estimation.frames import Frame
from harvestvs.harvest.config import PickConfig
from harvestvs.harvest.motion import JointPath, JointTracker, hold_at
from harvestvs.harvest.reach import VIEW_POSTURE, aim_camera, along_tool, flange_pose
from harvestvs.robot.tool import SUCTION_CUP, SuctionCupTool
from harvestvs.servo.controller import HybridController, ReferenceController
from harvestvs.servo.estimates import Calibration
from harvestvs.servo.trajectories import ApproachSpiral, TabulatedTrajectory
from harvestvs.transforms import Array

LOOK_AND_MOVE_STANDOFF_M = 0.10
"""Look and move: the lip this far in front of the fruit's estimated front at the pre-grasp pose [m]."""
STRAIGHT = np.array([0.0, 1.0, 0.0])
"""The first look: straight at the fruit wall (base +y)."""
RETRY_ANGLE_DEG = 20.0
SERVO_REASONS = ("lost_from_view", "approach_not_converged")
"""Failures of the visual approach itself (not of the view, the grasp or the pull)."""
SERVO_FAILURES = 4
"""That many in a row and the servo's estimates are restored to their start (:meth:`PickAgent._fail`)."""


def retry_views(outward: float) -> tuple[Array, Array, Array]:
    """View directions (base frame) of the retries: from ``RETRY_ANGLE_DEG`` above, then from the side away
    from the other arm (``outward``: the sign of base x pointing away from it), then from the side toward it
    (the first look is straight at the wall, +y). A direction is used only where its view and the lip at the
    fruit's front along it are within reach: a low fruit at the edge of the workspace is often reachable from
    above or from the side only. (Looking from the inner side first put one arm's wrist 8 mm from the other
    arm's parked cup.)"""
    a = np.deg2rad(RETRY_ANGLE_DEG)
    side = np.sign(outward) or 1.0
    return (
        np.array([0.0, np.cos(a), -np.sin(a)]),
        np.array([-side * np.sin(a), np.cos(a), 0.0]),  # the camera stands outward of the fruit, looking in
        np.array([side * np.sin(a), np.cos(a), 0.0]),
    )


class Phase(StrEnum):
    """The phases of a pick cycle (module docstring)."""

    IDLE = "idle"
    VIEW = "view"
    APPROACH = "approach"
    GRASP = "grasp"
    PULL = "pull"
    PLACE = "place"
    RELEASE = "release"


PHASES = tuple(Phase)


@dataclass(frozen=True)
class Target:
    """A fruit handed to an arm: planner id and estimated centre ``p_b`` (3,) [m] in that arm's base frame."""

    id: int
    p_b: Array


@dataclass(frozen=True)
class ArmInput:
    """What the arm's machine sees at time ``t`` [s]: joints (6,), the camera frame that arrived now (or None),
    and the cup's vacuum sensor."""

    t: float
    q: Array
    dq: Array
    frame: Frame | None
    holding: bool


@dataclass(frozen=True)
class ArmOutput:
    """Joint torques (6,) [N m], the vacuum command, and the image error of the approach [px] (NaN elsewhere)."""

    tau: Array
    vacuum: bool
    image_error_px: float = float("nan")


@dataclass
class PickRecord:
    """How one fruit went for this arm: outcome ``harvested`` / ``skipped``, the reason, attempts and timing [s]."""

    fruit: int
    arm: int
    t_start: float
    outcome: str = ""
    reason: str = ""
    attempts: int = 0
    t_end: float = float("nan")
    phase_s: dict[str, float] = field(default_factory=dict)
    approach_rms_px: float = float("nan")
    p_b_seen: Array | None = None
    """Where the eye-in-hand camera put the fruit's centre at the end of the approach [m, base frame] (through the
    estimated camera)."""
    p_b_found: Array | None = None
    """Where the search found the fruit [m, base frame] when that is in the other arm's half (handed over)."""
    p_b_sealed: Array | None = None
    """Where the fruit's centre was when the cup sealed on it [m, base frame]: the lip (the arm's kinematics) plus
    the fruit's radius along the tool axis; no camera (what the planner learns the fixed camera's error from)."""


EstimatorFactory = Callable[[], Estimator]


class GraspImage(NamedTuple):
    """Where the eye-in-hand camera sees the fruit when the arm is ready for the grasp: ``image`` (3,) the fruit's
    point ``(u, v, depth)`` [px, px, camera units] and ``flange_z`` [m] how far along the flange's axis that point is.
    A lab teaches it by showing (holds a fruit on the cup's axis ``flange_z`` out and records the image): the approach
    that ends on it needs no calibration."""

    image: Array
    flange_z: float


def grasp_image(camera: RGBDCamera, approach_depth_mm: float) -> GraspImage:
    """The grasp image of a point on the flange's axis at depth ``approach_depth_mm`` [camera units] in ``camera``
    (``T_parent_cam`` = flange -> camera): through the true camera, what teaching by showing records; through a
    believed one, what that belief expects."""
    T_e_c = np.asarray(camera.T_parent_cam)
    R, p = T_e_c[:3, :3], T_e_c[:3, 3]
    z_c = approach_depth_mm / camera.depth_scale  # [m]
    # a point (0, 0, s) of the flange in the camera: R^T ((0,0,s) - p); pick s so its z is z_c
    s = float((z_c + (R.T @ p)[2]) / R.T[2, 2])
    x = R.T @ (np.array([0.0, 0.0, s]) - p)
    return GraspImage(np.asarray(camera.project(x), float), s)


def pixel_rms(e: Array) -> float:
    """RMS [px] of the pixel rows ``(u, v)`` of three image points' error ``e = (u, v, depth) x 3`` (9,): the
    ``u``s, then the ``v``s, summed in that order (the same number as ``sqrt(mean(r_[e[0::3], e[1::3]] ** 2))``)."""
    x = e.tolist()
    total = 0.0
    for i in (0, 3, 6, 1, 4, 7):
        total += x[i] * x[i]
    return math.sqrt(total / 6)


class PickAgent:
    """The phase machine of arm ``arm`` (module docstring).

    ``controller``: the arm's visual servo (kept across fruit); ``calibration``: what the arm believes about
    its cameras; ``new_estimator``: a fresh camera estimator per approach; ``q_place``: where the arm waits,
    above the bin; ``drops``: the drop poses, used in turn (default: ``q_place``); ``dt``: control period [s];
    ``outward``: the sign of base x that points away from the other arm (where a retry looks from first).
    """

    def __init__(
        self,
        arm: int,
        controller: HybridController | ReferenceController,
        calibration: Calibration,
        new_estimator: EstimatorFactory,
        cfg: PickConfig,
        q_place: Array,
        dt: float,
        tool: SuctionCupTool = SUCTION_CUP,
        outward: float = 1.0,
        drops: Array | None = None,
        look_and_move: bool = False,
        features: str = "markers",
        grasp: GraspImage | None = None,
        mine: Callable[[Array], bool] | None = None,
    ) -> None:
        self.arm = arm
        self.mine = mine
        """Whether a fruit at a base-frame point is in this arm's half of the row (None: every point); one the search
        finds in the other half is handed over, not reached for across the other arm."""
        self.grasp = grasp_image(calibration.eih, cfg.approach_depth_mm) if grasp is None else grasp
        """The grasp image the approach ends on (taught by showing; default: through the believed camera)."""
        self.features = features
        """What the three feature points are (``markers`` or ``apple``): where the fruit's centre is among them."""
        self.look_and_move = look_and_move
        """No visual servo: a joint move to the pre-grasp pose from the fixed camera's estimate, then the grasp."""
        self.retry_views = retry_views(outward)
        self.ctrl = controller
        self.cal = calibration
        self.new_estimator = new_estimator
        self.cfg = cfg
        self.q_place = np.asarray(q_place, float)
        self.drops = self.q_place[None] if drops is None else np.atleast_2d(np.asarray(drops, float))
        self._n_drops = 0
        self.dt = dt
        self.tool = tool
        self.tracker = JointTracker(controller.dynamic.theta)
        self.phase = Phase.IDLE
        self.target: Target | None = None
        self.record: PickRecord | None = None
        self.records: list[PickRecord] = []
        self.events: list[tuple[float, int, int, str, str]] = []
        """``(t, arm, fruit, event, detail)`` in order."""
        self._path: JointPath | None = None
        self._t_phase = 0.0
        self._estimator: Estimator | None = None
        self._traj: TabulatedTrajectory | None = None
        self._t_traj = 0.0
        self._dy_hat: Array | None = None
        self._last_valid = 0.0
        self._err_sq: list[float] = []
        self._vacuum = False
        self._pull_end: Array | None = None
        self._plan: list[tuple[Array, Array]] = []
        """The current fruit's view poses and their directions, in the order they are tried (:meth:`_view_plan`)."""
        self._direction = STRAIGHT
        self._search_state = ""
        """This attempt's search: "" (none yet), "far" (looking from ``search_distance``), "done"."""
        self._servo_failures = 0
        """Visual approaches in a row that failed as :data:`SERVO_REASONS` (reset by another failure or a harvest)."""
        self._handlers: dict[Phase, Callable[[ArmInput], ArmOutput]] = {
            Phase.IDLE: self._idle, Phase.VIEW: self._view, Phase.APPROACH: self._approach, Phase.GRASP: self._grasp,
            Phase.PULL: self._pull, Phase.PLACE: self._place, Phase.RELEASE: self._release,
        }  # fmt: skip
        """Each phase's step."""
        self.ctrl.adapt = False

    # -- bookkeeping -------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        return self.phase is not Phase.IDLE

    @property
    def sensing(self) -> bool:
        """Whether the machine wants camera frames of its target now (the approach)."""
        return self.phase is Phase.APPROACH

    def _event(self, t: float, what: str, detail: str = "") -> None:
        fid = -1 if self.target is None else self.target.id
        self.events.append((t, self.arm, fid, what, detail))

    def _enter(self, phase: Phase, t: float, path: JointPath | None = None) -> None:
        if self.record is not None and self.phase is not Phase.IDLE:
            key = self.phase.value
            self.record.phase_s[key] = self.record.phase_s.get(key, 0.0) + (t - self._t_phase)
        self.phase, self._t_phase, self._path = phase, t, path
        self.ctrl.adapt = phase is Phase.APPROACH and self.ctrl.cfg.adapt

    def assign(self, target: Target, t: float, q: Array) -> str | None:
        """Start on ``target`` from joint state ``q``; returns None, or the reason it cannot (then nothing starts)."""
        if self.busy:
            raise RuntimeError(f"arm {self.arm} is busy ({self.phase.value}); wait until it is idle")
        views = self._view_plan(target.p_b)
        if not views:
            return "unreachable"
        self._plan = views
        self.target = target
        self.record = PickRecord(target.id, self.arm, t)
        self._event(t, "assigned")
        return self._start_attempt(t, q)

    def can_reach(self, p_b: Array) -> bool:
        """Whether a fruit at ``p_b`` [m, base frame] has a view pose and a grasp in reach (:meth:`_views`)."""
        return bool(self._views(np.asarray(p_b, float)))

    def _views(self, p_b: Array) -> list[Array]:
        """The view poses (joints) for a fruit at ``p_b`` [m, base frame], in the order they are tried: straight at
        the wall, then :attr:`retry_views`; a direction counts where both the view (``view_distance`` away) and
        the lip at the fruit's front along it (the blind move's end) are within reach."""
        return [q for q, _ in self._view_plan(p_b)]

    def _view_plan(self, p_b: Array) -> list[tuple[Array, Array]]:
        """:meth:`_views` with each pose's view direction (base frame)."""
        out = []
        for d in (STRAIGHT, *self.retry_views):
            lip = p_b - self.cfg.fruit_radius * d / np.linalg.norm(d)
            if self.look_and_move:  # the pre-grasp pose: the lip the standoff in front of the fruit's front
                q_view = aim_camera(lip, LOOK_AND_MOVE_STANDOFF_M, self.tool.T_flange_lip, VIEW_POSTURE, d)
            else:
                q_view = aim_camera(p_b, self.cfg.view_distance, self.cal.eih.T_parent_cam, VIEW_POSTURE, d)
            if q_view is None:
                continue
            if aim_camera(lip, 0.0, self.tool.T_flange_lip, q_view, d) is not None:
                out.append((q_view, d))
        return out

    def _start_attempt(self, t: float, q: Array) -> str | None:
        assert self.target is not None and self.record is not None
        if not self._plan:
            self._plan = self._view_plan(self.target.p_b)
        if not self._plan:
            self._finish(t, "skipped", "unreachable")
            return "unreachable"
        # a retry looks from another side (past the leaf that hid the fruit), where one is in reach
        q_view, self._direction = self._plan[self.record.attempts % len(self._plan)]
        self._search_state = ""
        self.record.attempts += 1
        self._enter(Phase.VIEW, t, JointPath.plan(np.vstack([q, q_view]), t, self.cfg.joint_speed))
        return None

    def _fail(self, t: float, q: Array, reason: str) -> None:
        """A failed attempt: retry from the view pose while attempts remain, else skip the fruit. After
        :data:`SERVO_FAILURES` visual approaches in a row that lost the fruit or did not converge, the servo's estimates
        go back to where they started (``servo_restored``): what it learnt has gone wrong."""
        assert self.record is not None
        self._event(t, "failed", reason)
        self._servo_failures = self._servo_failures + 1 if reason in SERVO_REASONS else 0
        if self._servo_failures >= SERVO_FAILURES and not self.look_and_move:
            self.ctrl.restore()
            self._servo_failures = 0
            self._event(t, "servo_restored", f"after {SERVO_FAILURES} approaches lost")
        self._vacuum = False
        if self.record.attempts <= self.cfg.retries and t - self.record.t_start < self.cfg.apple_budget_s:
            if self._start_attempt(t, q) is not None:  # could not even plan the view again: skipped
                self._go_home(t, q)
            return
        self._finish(t, "skipped", reason)
        self._go_home(t, q)

    def _finish(self, t: float, outcome: str, reason: str = "") -> None:
        assert self.record is not None
        if outcome == "harvested":
            self._servo_failures = 0
        if self.phase is not Phase.IDLE:
            self._enter(self.phase, t, self._path)  # close the phase's time
        self.record.outcome, self.record.reason, self.record.t_end = outcome, reason, t
        self._event(t, outcome, reason)
        self.records.append(self.record)
        self.record = None

    def home(self, t: float, q: Array) -> None:
        """Move (idle) from joint state ``q`` to the waiting pose over the bin."""
        self._go_home(t, q)

    def _go_home(self, t: float, q: Array) -> None:
        self._vacuum = False
        self._plan = []
        self._enter(Phase.IDLE, t, JointPath.plan(np.vstack([q, self.q_place]), t, self.cfg.joint_speed))
        self.target = None

    # -- control ---------------------------------------------------------------------------------
    def _track(self, inp: ArmInput) -> Array:
        if self._path is None:
            self._path = hold_at(inp.q, inp.t)
        return self.tracker(self._path, inp.t, inp.q, inp.dq)

    def hold(self, inp: ArmInput) -> Array:
        """Joint torques (6,) [N m] that keep following the current path (or hold still), with no phase change."""
        return self._track(inp)

    def step(self, inp: ArmInput) -> ArmOutput:
        """One control step: the phase's controller, and the phase transitions."""
        t, q = inp.t, inp.q
        rec = self.record
        if (
            rec is not None
            and self.phase in (Phase.VIEW, Phase.APPROACH, Phase.GRASP)
            and (t - rec.t_start > self.cfg.apple_budget_s)
        ):
            self._event(t, "failed", "time_budget")
            self._finish(t, "skipped", "time_budget")
            self._go_home(t, q)
        return self._handlers[self.phase](inp)

    def _idle(self, inp: ArmInput) -> ArmOutput:
        return ArmOutput(self._track(inp), False)

    def _view(self, inp: ArmInput) -> ArmOutput:
        tau = self._track(inp)
        assert self._path is not None
        if self._path.done(inp.t) and inp.t - self._path.t_end > 0.15 and self.look_and_move:
            self._blind_grasp(inp.t, inp.q)
        elif self._path.done(inp.t) and inp.t - self._path.t_end > 0.15:
            self._estimator = self.new_estimator()
            self.ctrl.reset()
            self._traj, self._dy_hat, self._err_sq = None, None, []
            self._last_valid = inp.t
            self._enter(Phase.APPROACH, inp.t, hold_at(inp.q, inp.t))
            self._event(inp.t, "approach")
        return ArmOutput(tau, False)

    def _approach(self, inp: ArmInput) -> ArmOutput:
        assert self._estimator is not None
        t, cfg = inp.t, self.cfg
        obs = self._estimator.update(t, inp.q, inp.dq, inp.frame, self._dy_hat)
        if obs.valid:
            self._last_valid = t
        if self._traj is None:
            if obs.valid and self._search_state == "far":
                self._aim_again(t, inp.q, obs.y)
                return ArmOutput(self._track(inp), False)
            if obs.valid:
                traj = ApproachSpiral.to_image(
                    self.cal.eih, obs.y, self.grasp.image, cfg.approach_s, cfg.spiral_radius_px, cfg.spiral_period_s,
                    anchor=0 if self.features == "apple" else None,
                )  # fmt: skip
                span = cfg.approach_s + cfg.approach_settle_s + 1.0
                self._traj = TabulatedTrajectory.sample(traj, self.dt, span)
                self._t_traj = t
            elif t - self._t_phase > cfg.lost_s:
                if not self._search(t, inp.q):
                    self._fail(t, inp.q, "not_in_view")
                return ArmOutput(self._track(inp), False)
            else:
                return ArmOutput(self._track(inp), False)
        ref = self._traj(t - self._t_traj)
        cmd = self.ctrl.step(obs, ref)
        self._dy_hat = cmd.diag.dy_hat
        err = pixel_rms(np.asarray(obs.y) - ref.y) if obs.valid else float("nan")
        t_rel = t - self._t_traj
        if t - self._last_valid > cfg.lost_s:
            self._fail(t, inp.q, "lost_from_view")
        elif t_rel >= cfg.approach_s and np.isfinite(err) and err < cfg.approach_tol_px:
            self._err_sq.append(err**2)
            self._begin_grasp(t, inp.q, obs.y)
        elif t_rel >= cfg.approach_s + cfg.approach_settle_s:
            self._fail(t, inp.q, "approach_not_converged")
        if np.isfinite(err) and t_rel <= cfg.approach_s:
            self._err_sq.append(err**2)
        return ArmOutput(cmd.tau, False, err)

    def _search(self, t: float, q: Array) -> bool:
        """The fruit is not in view: look for it from ``search_distance`` along the attempt's direction (once per
        attempt; not where the flange would be in the other arm's half). Whether a search move started."""
        cfg = self.cfg
        if self._search_state or cfg.search_distance <= 0 or self.target is None:
            return False
        self._search_state = "done"
        q_far = aim_camera(
            self.target.p_b, cfg.search_distance, self.cal.eih.T_parent_cam, VIEW_POSTURE, self._direction
        )
        if q_far is None or (self.mine is not None and not self.mine(flange_pose(q_far)[:3, 3])):
            return False  # (a search pose whose flange is in the other arm's half would reach across it)
        self._search_state = "far"
        self._event(t, "search", f"{cfg.search_distance:g} m")
        self._enter(Phase.VIEW, t, JointPath.plan(np.vstack([q, q_far]), t, cfg.joint_speed))
        return True

    def _aim_again(self, t: float, q: Array, y: Array) -> None:
        """Seen from the search pose: the target moves to where this image puts it (the believed camera) and the view
        is aimed at it again from ``view_distance`` along the same direction (where that is out of reach: the
        approach fails as not in view)."""
        assert self.target is not None
        self._search_state = "done"
        p_b, _ = self._seen_centre(q, y)
        q_view = aim_camera(p_b, self.cfg.view_distance, self.cal.eih.T_parent_cam, VIEW_POSTURE, self._direction)
        if q_view is None or not np.all(np.isfinite(p_b)):
            self._fail(t, q, "not_in_view")
            return
        moved = float(np.linalg.norm(p_b - self.target.p_b))
        self.target = Target(self.target.id, p_b)
        self._event(t, "found", f"{moved:.3f} m from the estimate")
        if self.mine is not None and not self.mine(p_b) and self.record is not None:
            self.record.p_b_found = p_b
            self._finish(t, "handed_over", "other_half")  # the planner gives it to the other arm
            self._go_home(t, q)
            return
        self._enter(Phase.VIEW, t, JointPath.plan(np.vstack([q, q_view]), t, self.cfg.joint_speed))

    def _seen_centre(self, q: Array, y: Array) -> tuple[Array, float]:
        """Where image ``y`` (9,) puts the fruit's centre [m, base frame] through the believed camera, and how far its
        front is behind the image's anchor point [m]. Markers: their centroid is 0.71 r in front of the fruit's centre
        (they sit 45 deg off its axis) and 0.29 r behind its front; the apple's features: point 1 is its centre."""
        pts = self.cal.eih.back_project(np.asarray(y, float).reshape(3, 3))
        r = self.cfg.fruit_radius
        if self.features == "apple":
            x_c, behind_front = pts[0], r
        else:
            x_c, behind_front = pts.mean(axis=0), (1.0 - np.cos(np.pi / 4)) * r
        T_b_c = flange_pose(q) @ np.asarray(self.cal.eih.T_parent_cam)
        centre_c = x_c + np.array([0.0, 0.0, r - behind_front])  # the markers' centroid pushed 0.71 r further
        return T_b_c[:3, :3] @ centre_c + T_b_c[:3, 3], behind_front

    def _begin_grasp(self, t: float, q: Array, y: Array) -> None:
        assert self.record is not None
        self.record.approach_rms_px = float(np.sqrt(np.mean(self._err_sq))) if self._err_sq else float("nan")
        # how far the lip must go: the fruit's front along the flange z, minus the lip; the move may go on by the
        # overshoot
        y3 = np.asarray(y, float).reshape(3, 3)
        d = y3[0, 2] if self.features == "apple" else y3[:, 2].mean()  # the anchor's depth
        self.record.p_b_seen, behind_front = self._seen_centre(q, y)
        # the taught distance of the grasp image, plus what the depth still differs from it (small once converged,
        # so the believed depth scale barely matters)
        z_e = self.grasp.flange_z + float(d - self.grasp.image[2]) / self.cal.eih.depth_scale
        expected = z_e - behind_front - self.tool.length
        self._grasp_move(t, q, expected)

    def _blind_grasp(self, t: float, q: Array) -> None:
        """Look and move: from the pre-grasp pose, the blind move along the tool axis by the standoff and the
        overshoot (no image)."""
        self._grasp_move(t, q, LOOK_AND_MOVE_STANDOFF_M)

    def _grasp_move(self, t: float, q: Array, expected: float) -> None:
        """Vacuum on and the blind move along the tool axis: ``expected`` [m] to the fruit's front, plus the
        overshoot (the reachable part of it); ``grasp_unreachable`` when not even ``expected`` is in reach."""
        travel = expected + self.cfg.grasp_overshoot
        path = along_tool(q, travel, self.tool.T_flange_lip, min_length=expected) if expected > 0 else None
        if path is None:
            self._fail(t, q, "grasp_unreachable")
            return
        self._vacuum = True
        self._event(t, "grasp", f"travel {travel:.3f} m")
        length = travel * (len(path) - 1) / max(1, int(np.ceil(abs(travel) / 0.01)))  # the reachable part
        self._enter(Phase.GRASP, t, JointPath(path, t, max(0.3, length / self.cfg.grasp_speed)))

    def _grasp(self, inp: ArmInput) -> ArmOutput:
        t, q = inp.t, inp.q
        if inp.holding:
            self._event(t, "sealed")
            if self.record is not None:
                T_lip = flange_pose(q) @ self.tool.T_flange_lip
                self.record.p_b_sealed = T_lip[:3, 3] + self.cfg.fruit_radius * T_lip[:3, 2]
            path = along_tool(q, -self.cfg.pull_distance, self.tool.T_flange_lip)
            if path is None:
                self._fail(t, q, "pull_unreachable")
                return ArmOutput(self._track(inp), self._vacuum)
            self._pull_end = path[-1]
            self._enter(Phase.PULL, t, JointPath(path, t, self.cfg.pull_s))
        else:
            assert self._path is not None
            if self._path.done(t) and t - self._path.t_end > 0.2:
                self._fail(t, q, "missed_grasp")
        return ArmOutput(self._track(inp), self._vacuum)

    def _pull(self, inp: ArmInput) -> ArmOutput:
        t, q = inp.t, inp.q
        tau = self._track(inp)
        assert self._path is not None and self._pull_end is not None
        if not inp.holding:
            self._fail(t, q, "seal_lost")
            return ArmOutput(tau, self._vacuum)
        if self._path.done(t):
            gap = float(np.linalg.norm(flange_pose(q)[:3, 3] - flange_pose(self._pull_end)[:3, 3]))
            if gap < self.cfg.pull_tol:
                self._event(t, "detached")
                # back off further along the tool axis before turning to the bin: a joint-space swing from the
                # wall would drag the fruit through the branches below it
                back = along_tool(q, -self.cfg.retreat_distance, self.tool.T_flange_lip, min_length=0.0)
                way = [q] if back is None else [q, back[-1]]
                drop = self.drops[self._n_drops % len(self.drops)]
                self._n_drops += 1
                self._enter(Phase.PLACE, t, JointPath.plan(np.vstack([*way, drop]), t, self.cfg.joint_speed))
            elif t - self._path.t_end > 1.0:
                self._vacuum = False
                self._event(t, "failed", "stem_will_not_release")
                assert self.record is not None
                self._finish(t, "skipped", "stem_will_not_release")
                self._go_home(t, q)
        return ArmOutput(tau, self._vacuum)

    def _place(self, inp: ArmInput) -> ArmOutput:
        tau = self._track(inp)
        assert self._path is not None
        if not inp.holding:
            self._event(inp.t, "dropped")
            self._finish(inp.t, "skipped", "dropped")
            self._go_home(inp.t, inp.q)
            return ArmOutput(tau, False)
        if self._path.done(inp.t) and inp.t - self._path.t_end > 0.1:
            self._vacuum = False
            self._enter(Phase.RELEASE, inp.t, self._path)
        return ArmOutput(tau, self._vacuum)

    def _release(self, inp: ArmInput) -> ArmOutput:
        tau = self._track(inp)
        if inp.t - self._t_phase >= self.cfg.release_s:
            self._finish(inp.t, "harvested")
            self._go_home(inp.t, inp.q)  # back to the waiting pose (clear of the other arm) unless assigned first
        return ArmOutput(tau, False)
