"""A harvest episode along the fruit wall with both arms: compose the scene, the sensors and one
:class:`~harvestvs.harvest.agent.PickAgent` per arm, and step them.

At each base stop: settle, look with the fixed camera (detect every apple in view: projected centres with
the sensor's noise, or the detector on a rendered frame), register the fruit
(:class:`~harvestvs.harvest.planner.Planner`), then give each idle arm its next fruit until neither has one;
advance the base by ``stop_spacing`` and repeat. The physics may step finer than the control period
(``substeps``). Truth is used for three things only, all outside the robot: which simulated apple a
planned fruit is (to pick the marker sites of the projected sensor), the collision count and the final
inventory (an apple counts as harvested when it lies in the bin at the end).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.estimation.estimator import EstimatorConfig
from harvestvs.estimation.factory import believed_calibration, build_servo, initial_estimates, make_estimator
from harvestvs.harvest.agent import PHASES, ArmInput, PickAgent, PickRecord, Target, grasp_image
from harvestvs.harvest.config import PickConfig
from harvestvs.harvest.planner import Planner
from harvestvs.harvest.reach import VIEW_POSTURE, cup_down
from harvestvs.robot.tool import SUCTION_CUP
from harvestvs.servo.controller import ControllerConfig
from harvestvs.servo.estimates import Calibration, Uncertainty
from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.bin_store import BinStore
from harvestvs.sim.collisions import CollisionMonitor
from harvestvs.sim.config import SceneConfig
from harvestvs.sim.fixed_camera import FixedCameraLook
from harvestvs.sim.gripper import SuctionCup
from harvestvs.sim.odometry import Odometry, OdometryConfig
from harvestvs.sim.rendered_sensor import make_sensor
from harvestvs.sim.scene import FIXED_CAM, BinInfo, build_orchard, camera_pose_world
from harvestvs.sim.sensors import FeatureSensor, Hint, SensorConfig
from harvestvs.sim.wind import Wind, WindConfig
from harvestvs.transforms import Array, inv_T, make_T
from harvestvs.trials.closed_loop import StageTimes, true_cameras
from harvestvs.validation import FieldError, bounded, check_fields

HOME_Q = (-1.87, -0.688, 2.428, -3.311, -1.571, 0.75)
"""Both arms start folded over the bin, cup down (and return there between stops)."""
NOMINAL = Uncertainty(intrinsics=0.05, rotation_deg=3.0, translation_m=0.02, inertial=0.5)
"""A harvest robot's calibration from datasheets and CAD: a D435's factory intrinsics are good to a few percent,
a bolted mount to ~2 cm and ~3 deg; no hand-eye or camera-to-base calibration is run."""
TRUTH_MATCH_PX = 25.0
"""A detection within this of a true apple centre's projection [px] is that apple (sim-side bookkeeping)."""
FIXED_COLOR_720 = Intrinsics(fu=920.0, fv=920.0, u0=640.0, v0=360.0, width=1280, height=720)
"""The fixed camera of a harvest: a D435's colour stream at 1280x720 (69 x 42 deg). From the stand the fruit is
1.6-2.1 m away, where the 3.5 mm markers are ~1.8 px in radius (at 640x480 they would be under a pixel and
the rendered source could not find them)."""


def harvest_scene() -> SceneConfig:
    """The default row of a harvest: nine trees (8 m) with their fruiting zone at 0.85-1.3 m (the branches; the
    apples hang below them), suction cups, a bin, the base 1 m from the row with the arms 0.9 m up, and the
    fixed camera on a 2.4 m stand behind the arms (so the arms at rest do not hide the fruit from it); the physics
    at the harvest's 2 ms control period."""
    return SceneConfig(
        n_trees=9, branches_per_tree=10, apples_per_tree=10, branch_heights=(0.85, 1.3), end_effector="suction_cup",
        timestep=2e-3,
        bin=True, base_xy=(-3.0, -1.0), arm_mount_height=0.9, arm_q0=HOME_Q, fixed_cam_offset_y=-0.35,
        fixed_cam_height=2.4, fixed_cam_target=(-3.0, 0.0, 0.9), fixed_intrinsics=FIXED_COLOR_720,
    )  # fmt: skip


NEIGHBOUR_M = 0.35
"""The planner's fruit within this of a target [m] are handed to the cameras with it (their predicted image points:
the acquisition's constellation, :meth:`~harvestvs.perception.tracking.TargetTracker.acquire`)."""
HALF_MARGIN_M = 0.05
"""An arm's search may find its fruit this far [m] into the other arm's half and still take it (farther: handed over)."""
HARVEST_CONTROLLERS = ("hybrid", "reference", "look_and_move", "oracle")
"""What a harvest's ``controller`` may be (:class:`HarvestConfig`)."""


@dataclass(frozen=True)
class HarvestConfig:
    """One harvest episode (a pure value: the run directory stores it)."""

    controller: Literal["hybrid", "reference", "look_and_move", "oracle"] = "hybrid"
    """Which controller approaches each fruit: ``hybrid`` (the visual servo on both cameras), ``reference`` (on the
    eye-in-hand camera only), ``look_and_move`` (no image feedback: a joint move to a pre-grasp pose from the fixed
    camera's estimate, then the blind grasp; what most commercial harvesters do) or ``oracle`` (the hybrid with the
    true cameras and arm, not adapting: what calibration could buy at best)."""
    seed: int = bounded(0, ge=0, le=2**31 - 1)
    """Seed of the estimates and sensor noise; also of the row layout unless ``scene.seed`` is set."""
    stops: int = bounded(6, ge=1, le=100)
    """Base stops along the row."""
    stop_spacing: float = bounded(1.2, gt=0, le=10)
    """Base advance between stops [m]."""
    base_move_s: float = bounded(3.0, gt=0, le=60)
    """Duration of each advance [s]."""
    settle_s: float = bounded(0.5, ge=0, le=10)
    """Wait after an advance before the fixed camera looks [s]."""
    window_m: float = bounded(0.7, gt=0, le=5)
    """Fruit within this of the base centre along the row [m] are worked from a stop."""
    search_depth_m: float = bounded(2.5, gt=0, le=10)
    """Fixed-camera detections farther than this [m] are ignored (the next row)."""
    learn_offsets: bool = True
    """The planner corrects the fixed camera's fruit estimates by where the cup sealed on the harvested ones (an affine
    map in the base frame, :class:`~harvestvs.harvest.correction.FixedCameraCorrection`)."""
    max_duration: float = bounded(600.0, gt=0, le=36000)
    """Simulated-time limit of the episode [s] (it ends earlier when the last stop is done)."""
    substeps: int = bounded(1, ge=1, le=20)
    """Physics steps per control period (contact-rich grasps may want a finer step)."""
    log_every: int = bounded(20, ge=1, le=100_000)
    """Log one sample every this many control steps."""
    pick: PickConfig = field(default_factory=PickConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    """The wind (:mod:`harvestvs.sim.wind`): ``calm`` (the still orchard) by default, ``breeze`` or ``gusty``."""
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    """How the base's pose along the row is known (:mod:`harvestvs.sim.odometry`): 1 % of the distance and
    0.5 deg per metre of drift by default; whatever the planner derives from the base pose carries it."""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=lambda: EstimatorConfig(complete_markers=True))
    """The camera estimator: the tracking experiments' two-model fruit filter (``imm``: a calm model and swinging
    ones), since wind swings the fruit (the calm model alone, ``cv`` at 0.02 m/s^2, lagged a gust: gusty seeds 0-4, 94
    of 130 attempted in the bin against 110 of 127; docs/DECISIONS.md, record 33); a marker one camera lost is filled
    from the other (``complete_markers``: from the 2.4 m stand the fixed camera sees a fruit's lower markers at a
    grazing angle and often loses one)."""
    gains: ControllerConfig = field(
        default_factory=lambda: ControllerConfig(K1=1e-4, dt=2e-3, null_gain=0.0, fruit_rate_error=0.5)
    )
    """The visual servo's gains: half the tracking experiments' image stiffness ``K1``, since the approach ends at
    ~0.3 m, where the image gain is highest and a 30 Hz camera with a frame of latency is near its stability edge;
    the control period 2 ms (500 Hz), the rate of the torque interface of the arm a lab drives (a UR e-Series'
    RTDE ``directTorque``), where the tracking experiments keep the paper's 1 kHz. The same harvest as at 1 ms on
    every seed measured, at twice the speed (docs/DECISIONS.md, record 24). No secondary task in the null space
    (``null_gain`` 0): the approach starts from a view posture whose wrist passes near its singularity, where the
    uncalibrated ``Q_hat``'s null direction is not the image's, and the task fought the approach (breeze seed 0: 12 of
    43 in the bin with it, 28 of 31 without); and the approach folds the elbow past 97 % of the model's +-pi and turns
    q4 past 97 % of 2 pi, where the limit stop held it (breeze seeds 0-4: 130 of 146; record 32). The identification
    weighs a frame by how fast the fruit moved in it (``fruit_rate_error`` 0.5: gusty seeds 0-4, 120 of 132 in the bin
    against 110 of 127; record 33)."""
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    """What the arms believe about their cameras and arm: the tracking experiments' (and the paper's) uncertainty by
    default, nothing calibrated (intrinsics and depth scale 25 %, rotations 8 deg, translations 3 cm, inertia 50 %;
    the fixed camera then places fruit 0.2-0.5 m off until the harvested fruit correct it, and the eye-in-hand
    camera searches for the first ones); ``NOMINAL`` is a datasheet-and-CAD belief (5 %, 3 deg, 2 cm)."""
    scene: SceneConfig = field(default_factory=harvest_scene)

    def __post_init__(self) -> None:
        if self.controller not in HARVEST_CONTROLLERS:
            raise FieldError(
                "HarvestConfig",
                "controller",
                f"must be one of {', '.join(HARVEST_CONTROLLERS)}, got {self.controller!r}",
            )
        check_fields(self)
        if self.scene.end_effector != "suction_cup":
            raise FieldError("HarvestConfig", "scene.end_effector", 'a harvest needs "suction_cup"')
        if not self.scene.bin:
            raise FieldError("HarvestConfig", "scene.bin", "a harvest needs the bin (true)")
        if abs(self.scene.timestep * self.substeps - self.gains.dt) > 1e-12:
            raise FieldError(
                "HarvestConfig", "scene.timestep",
                f"must be gains.dt / substeps = {self.gains.dt / self.substeps:g} s, got {self.scene.timestep:g}",
            )  # fmt: skip
        if self.sensor.rate_hz * self.gains.dt > 1.0 + 1e-9:
            raise FieldError(
                "HarvestConfig", "sensor.rate_hz", f"must be at most the control rate {1 / self.gains.dt:g} Hz"
            )

    @property
    def scene_seed(self) -> int:
        return self.seed if self.scene.seed is None else self.scene.seed


@dataclass
class ArmRig:
    """One arm's pieces: its phase machine, camera sensor, cup and joint addresses."""

    agent: PickAgent
    sensor: FeatureSensor
    cup: SuctionCup
    calibration: Calibration
    qadr: Array
    vadr: Array
    act: Array
    apple: int | None = None
    """The simulated apple its current fruit is (truth, for the projected sensor and the inventory)."""
    sensing: tuple[int, int] | None = None
    """(fruit, attempt) the sensor was last pointed at: a new approach (new fruit or retry) re-points it."""

    qsl: slice | Array = field(init=False)
    vsl: slice | Array = field(init=False)
    asl: slice | Array = field(init=False)
    """``qadr``, ``vadr``, ``act`` as slices where they are consecutive (the loop reads and writes through them)."""

    def __post_init__(self) -> None:
        self.qsl, self.vsl, self.asl = (_as_slice(a) for a in (self.qadr, self.vadr, self.act))


def _as_slice(idx: Array) -> slice | Array:
    """``idx`` as a slice when it is a run of consecutive indices (a view instead of a gather), else itself."""
    i = np.asarray(idx)
    if len(i) and np.array_equal(i, np.arange(i[0], i[0] + len(i))):
        return slice(int(i[0]), int(i[0]) + len(i))
    return i


@dataclass
class HarvestResult:
    """What an episode produced: the config, logged series, per-fruit records, events and metrics."""

    config: HarvestConfig
    series: dict[str, Array]
    records: list[dict[str, Any]]
    events: list[tuple[float, int, int, str, str]]
    """``(t [s], arm, fruit, event, detail)`` of both arms in time order."""
    metrics: dict[str, Any]
    collisions: list[tuple[float, int, str, str]] = field(default_factory=list)
    """``(t [s], arm, kind, geom)`` of each new arm contact with the wall's structure (arm -1: arm-arm)."""


SERIES = ("t", "base_x", "q", "tau", "phase", "image_error_px", "vacuum", "holding")


LAND_S = 0.6
"""Physics after an episode [s] before the bin is counted: an apple released 0.33 m above it falls in 0.26 s."""


DROP_X_MID = 0.3
"""|x| of the middle of each arm's half of the bin [m, mobile-base frame]: where the arm waits."""
DROP_X_INNER = 0.25
"""Innermost drop point |x| [m]: an arm dropping there stays clear of the other arm working near the middle
(at 0.15 m, projected seed 4 brought a waiting wrist within 8 mm of the other arm's)."""


def drop_points(b: BinInfo, side: float, n: int, radius: float) -> list[tuple[float, float]]:
    """``n`` drop points ``(x, y)`` [m, mobile-base frame] over the half ``sign(x) = side`` of bin ``b``.

    One point: the middle of the half. More: ``ceil(n/2)`` columns from ``DROP_X_INNER`` to a fruit
    ``radius`` (+ 2 cm) inside the end wall, in two rows a radius either side of the middle, zig-zagging
    between the rows so that consecutive drops (and the first layer) spread along the bin.
    """
    if n == 1:
        return [(side * DROP_X_MID, b.centre[1])]
    cols = -(-n // 2)
    x_out = max(b.half[0] - radius - 0.02, DROP_X_INNER)
    xs = np.linspace(DROP_X_INNER, x_out, cols) if cols > 1 else np.array([DROP_X_MID])
    dy = min(radius, max(b.half[1] - radius, 0.0))
    rows = (b.centre[1] - dy, b.centre[1] + dy)
    pts = [(side * float(x), rows[j % 2]) for j, x in enumerate(xs)]
    pts += [(side * float(x), rows[(j + 1) % 2]) for j, x in enumerate(xs)]
    return pts[:n]


class HarvestStageTimes(StageTimes):
    """Wall time [s] per stage of a harvest episode's loop, accumulated by :meth:`HarvestEpisode.run` when given one."""

    STAGES = (
        "episode, base, planner", "sensors", "arms (phase machines, controller, estimator, paths)", "physics",
        "stems, cups and the bin", "collisions", "logging",
    )  # fmt: skip


def _no_lap(stage: str) -> None:
    """The stage clock when nobody times the loop."""


class HarvestEpisode:
    """Builds and steps one episode (module docstring); :meth:`run` returns a :class:`HarvestResult`."""

    def __init__(self, cfg: HarvestConfig) -> None:
        self.cfg = cfg
        self.orchard = build_orchard(
            replace(cfg.scene, seed=cfg.scene_seed), markers=cfg.sensor.feature_kind == "markers"
        )
        o, m = self.orchard, self.orchard.model
        self.data = o.make_data()
        rng = np.random.default_rng(cfg.seed)
        self.look = FixedCameraLook(o, cfg.sensor, cfg.search_depth_m, np.random.default_rng(cfg.seed + 20_000))
        """The fixed camera's apple detections (simulated; what a camera would report)."""
        self.breaker = StemBreaker(o)
        self.wind = Wind(cfg.wind, o, cfg.gains.dt, np.random.default_rng(cfg.seed + 40_000))
        """Sways the twigs near the base (truth: the robot knows nothing of it)."""
        self.store = BinStore(o)
        """Apples at rest in the bin, out of the dynamics (truth; :mod:`harvestvs.sim.bin_store`)."""
        self.collisions = CollisionMonitor(o)
        self.planner = Planner(cfg.pick.min_separation, learn=cfg.learn_offsets)
        self.arms: list[ArmRig] = []
        for k in range(2):
            eih_true, fixed_true = true_cameras(o, self.data, k)
            cal = believed_calibration(cfg.controller, eih_true, fixed_true, cfg.uncertainty, rng)  # oracle: the truth
            est, gains = initial_estimates(cfg.controller, cal, cfg.uncertainty, cfg.gains, rng)
            servo: Literal["hybrid", "reference"] = "reference" if cfg.controller == "reference" else "hybrid"
            # (look and move steps no servo: its phase machine uses the controller's dynamic estimate only)
            ctrl = build_servo(servo, cal, est, cfg.sensor.camera, gains, cfg.estimator).controller
            names = o.arms[k]
            q_place, drops = self._place_pose(k), self._drop_poses(k)
            # the side of this arm's base frame away from the other arm (where its retries look from first)
            T_k, T_o = o.T_world_base(self.data, k), o.T_world_base(self.data, 1 - k)
            outward = float(np.sign((T_k[:3, :3].T @ (T_k[:3, 3] - T_o[:3, 3]))[0]))
            agent = PickAgent(
                k, ctrl, cal, self._estimator_factory(cal), cfg.pick, q_place, cfg.gains.dt, SUCTION_CUP, outward, drops,
                look_and_move=cfg.controller == "look_and_move", features=cfg.sensor.feature_kind,
                grasp=grasp_image(eih_true, cfg.pick.approach_depth_mm),  # taught by showing: the true camera's
                mine=self._half_of(k),
            )  # fmt: skip
            rng_k = np.random.default_rng(cfg.seed + 10_000 + k)
            sensor = make_sensor(
                o, k, 0, cfg.sensor, rng_k, fixed=cfg.controller in ("hybrid", "oracle"), believed=(cal.eih, cal.fixed)
            )
            qadr = np.array([m.joint(j).qposadr[0] for j in names.joints])
            vadr = np.array([m.joint(j).dofadr[0] for j in names.joints])
            act = np.array([m.actuator(a).id for a in names.actuators])
            self.arms.append(ArmRig(agent, sensor, SuctionCup(o, k), cal, qadr, vadr, act))
            agent.home(0.0, self.data.qpos[qadr].copy())
        self.odometry = Odometry(cfg.odometry, self._T_world_mobile(), np.random.default_rng(cfg.seed + 30_000))
        """The base pose the robot believes (the planner's row frame); the truth stays with the simulation."""
        self.base_adr = m.joint(o.base_joints[0]).qposadr[0]
        self._base_body = m.body(o.base_body).id
        self.base_act = m.actuator(f"{o.base_joints[0]}_servo").id
        self.stop = 0
        self.mode: Literal["settle", "work", "move", "done"] = "settle"
        self._t_mode = 0.0
        self._move_from = self._move_to = float(self.data.qpos[self.base_adr])
        self._in_reach: list[int] = []
        self.detections_per_stop: list[int] = []
        self._synced = [0, 0]
        self._assigned_at: tuple[Any, ...] | None = None
        self.truth: dict[int, int | None] = {}
        """Planner fruit id -> simulated apple index (None: a false detection)."""
        self._seen: dict[tuple[int, int, float], Array] = {}
        """Where the eye-in-hand camera saw each attempted fruit [m, world: through the odometry's error at the time],
        by (arm, fruit, start)."""
        self._T_world_row: dict[int, Array] = {}
        """Per stop, the believed row frame in the world (truth: odometry's error there), to put the planner's estimates
        beside the truth in ``events.csv``."""
        self._apple_p0 = np.array([self.data.body(a.body).xpos.copy() for a in o.apples]).reshape(-1, 3)
        """Where each apple hung at the start [m, world] (truth, for events.csv)."""
        self.in_reach = self._apples_in_reach()
        """The apples the machine could pick if it knew where they hang (truth; the denominator of
        ``success_of_in_reach``)."""

    # -- building ---------------------------------------------------------------------------------
    def _apples_in_reach(self) -> list[int]:
        """Apples whose true centre lies in some stop's window (``window_m`` of the base centre along the row) with
        a view pose and a grasp in reach of the arm whose half of the row it is in (:meth:`PickAgent.can_reach`),
        the base at its planned stops (truth)."""
        cfg, o = self.cfg, self.orchard
        x0 = float(self._T_world_mobile()[0, 3])
        T_b_w = [inv_T(o.T_world_base(self.data, k)) for k in range(2)]
        out = []
        for i, p in enumerate(self._apple_p0):
            for stop in range(cfg.stops):
                shift = stop * cfg.stop_spacing  # the base moves along world x
                if abs(p[0] - (x0 + shift)) > cfg.window_m:
                    continue
                k = Planner.side(p[0] - (x0 + shift))
                q = p - np.array([shift, 0.0, 0.0])
                if self.arms[k].agent.can_reach(T_b_w[k][:3, :3] @ q + T_b_w[k][:3, 3]):
                    out.append(i)
                    break
        return out

    def _estimator_factory(self, cal: Calibration) -> Callable[[], Any]:
        """A fresh estimator for each approach (the factory's, for the sensor's camera)."""
        cfg = self.cfg
        camera, hybrid = cfg.sensor.camera, cfg.controller in ("hybrid", "oracle")
        return lambda: make_estimator(cfg.estimator, cal, camera, cfg.gains.dt, needs_fixed=hybrid)

    def _place_pose(self, arm: int, xy: tuple[float, float] | None = None) -> Array:
        """Cup-down pose over the bin at ``xy`` [m, mobile-base frame] (default: the middle of the arm's half),
        from the machine's geometry and the nominal kinematics."""
        o, b = self.orchard, self.orchard.bin
        assert b is not None
        T_w_mb = self._T_world_mobile()
        T_b_mb = inv_T(o.T_world_base(self.data, arm)) @ T_w_mb
        x, y = xy if xy is not None else ((-1.0 if arm == 0 else 1.0) * DROP_X_MID, b.centre[1])
        p_mb = np.array([x, y, b.centre[2] + self.cfg.pick.place_height])
        p_b = T_b_mb[:3, :3] @ p_mb + T_b_mb[:3, 3]
        q = cup_down(p_b, VIEW_POSTURE, SUCTION_CUP.T_flange_lip)
        if q is None:
            raise ValueError(
                f"arm {arm} cannot reach its drop pose ({x:.2f}, {y:.2f}) m over the bin (pick.place_height?)"
            )
        return q

    def _drop_poses(self, arm: int) -> Array:
        """The arm's ``pick.drop_spots`` drop poses: :func:`drop_points` over its half of the bin."""
        b = self.orchard.bin
        assert b is not None
        pts = drop_points(b, -1.0 if arm == 0 else 1.0, self.cfg.pick.drop_spots, self.cfg.pick.fruit_radius)
        return np.array([self._place_pose(arm, p) for p in pts])

    def _half_of(self, arm: int) -> Callable[[Array], bool]:
        """Whether a point of arm ``arm``'s base frame [m] is in its half of the row (the planner's split at the
        mobile base's centre, :meth:`~harvestvs.harvest.planner.Planner.side`), with ``HALF_MARGIN_M`` of slack."""
        T_mb_b = inv_T(self._T_world_mobile()) @ self.orchard.T_world_base(self.data, arm)  # fixed on the base

        def mine(p_b: Array) -> bool:
            x = float(T_mb_b[0, :3] @ p_b + T_mb_b[0, 3])
            return x >= -HALF_MARGIN_M if arm == 1 else x < HALF_MARGIN_M

        return mine

    def _T_world_mobile(self) -> Array:
        """The mobile base's true pose [4x4, world] (the simulation's side)."""
        b = self.data.body(self.orchard.base_body)
        return make_T(b.xmat.reshape(3, 3), b.xpos)

    def _T_row_mobile(self) -> Array:
        """The mobile base's pose the robot believes [4x4, row frame]: odometry."""
        return self.odometry.believed(self._T_world_mobile())

    def _T_row_base(self, arm: int) -> Array:
        """Arm ``arm``'s base pose the robot believes [4x4, row frame]: odometry and the arm's mount on the base."""
        T_w_mb = self._T_world_mobile()
        return self.odometry.believed(T_w_mb) @ inv_T(T_w_mb) @ self.orchard.T_world_base(self.data, arm)

    # -- the fixed camera's look ----------------------------------------------------------------------
    def _detect(self) -> list[tuple[float, float, float]]:
        """Apple detections ``(u, v, depth [mm])`` in the fixed camera now (:mod:`harvestvs.sim.fixed_camera`)."""
        return self.look.detect(self.data, self.breaker.attached(self.data))

    def _search(self, t: float) -> None:
        """Look, register new fruit, and decide which known fruit are in reach from this stop."""
        dets = self._detect()
        self.detections_per_stop.append(len(dets))
        self._T_world_row[self.stop] = self._T_world_mobile() @ inv_T(self._T_row_mobile())
        ref = self.arms[1]  # the fruit's row position from one arm's estimated fixed camera
        T_w_b = self._T_row_base(1)  # odometry: the row frame the planner keeps its fruit in
        x0 = float(self._T_row_mobile()[0, 3])
        looks, pts = [], []
        T_b_f = np.asarray(ref.calibration.fixed.T_parent_cam)
        for u, v, dmm in dets:
            x_c = ref.calibration.fixed.back_project(np.array([[u, v, dmm]]))[0]
            looks.append(T_b_f[:3, :3] @ x_c + T_b_f[:3, 3])
            pts.append(self.planner.place(looks[-1], T_w_b))  # corrected by what the harvested fruit taught
        truth = self._truth_of(dets)
        # only fruit in this stop's window are registered: the view's edges are where the uncalibrated fixed
        # camera is least accurate, and those fruit are seen again nearer the middle from the next stop
        keep = [i for i, p in enumerate(pts) if abs(p[0] - x0) <= self.cfg.window_m]
        looks_kept = np.array([looks[i] for i in keep]).reshape(-1, 3)
        new = self.planner.add_detections(looks_kept, T_w_b, self.stop)
        for f, i in zip(new, [truth[i] for i in keep], strict=True):
            if f is not None:
                self.truth[f.id] = i
        self._in_reach = [
            f.id for f in self.planner.fruits if f.status == "pending" and abs(f.p_row[0] - x0) <= self.cfg.window_m
        ]

    # -- assignment ---------------------------------------------------------------------------------
    def _p_base(self, arm: int, p_row: Array) -> Array:
        T = inv_T(self._T_row_base(arm))
        return T[:3, :3] @ p_row + T[:3, 3]

    def _truth_of(self, dets: list[tuple[float, float, float]]) -> list[int | None]:
        """The simulated apple behind each detection: the attached apple whose centre projects nearest to it in
        the true fixed camera (within ``TRUTH_MATCH_PX``), None for a false detection. Truth, sim side only."""
        o, d = self.orchard, self.data
        cam = o.camera(FIXED_CAM).model
        T_c_w = inv_T(camera_pose_world(o, d, FIXED_CAM))
        attached = self.breaker.attached(d)
        uv = np.full((len(o.apples), 2), np.inf)
        for i, a in enumerate(o.apples):
            x = T_c_w[:3, :3] @ d.body(a.body).xpos + T_c_w[:3, 3]
            if attached[i] and x[2] > 0.05:
                uv[i] = cam.project(x)[:2]
        out: list[int | None] = []
        for u, v, _ in dets:
            dist = np.hypot(uv[:, 0] - u, uv[:, 1] - v)
            i = int(np.argmin(dist)) if len(dist) else -1
            out.append(i if i >= 0 and dist[i] < TRUTH_MATCH_PX else None)
        return out

    def _assign(self, t: float) -> None:
        a0, a1 = self.arms[0].agent, self.arms[1].agent
        if a0.busy and a1.busy:
            return
        # what the assignment depends on: the arms' states and targets, the finished records, the fruit in reach
        # (an idle arm waiting for the other to move away asks again only when one of them changed)
        ids = tuple(None if a.target is None else a.target.id for a in (a0, a1))
        state = (a0.busy, a1.busy, *ids, *self._synced, len(self._in_reach), self.stop)
        if state == self._assigned_at:
            return
        self._assigned_at = state
        x0 = float(self._T_row_mobile()[0, 3])
        for k, rig in enumerate(self.arms):
            if rig.agent.busy:
                continue
            other = self.arms[1 - k].agent
            other_x = None
            if other.target is not None:
                other_x = float(self.planner.fruits[other.target.id].p_row[0])
            while True:
                f = self.planner.next_for(k, x0, other_x, self._in_reach)
                if f is None:
                    break
                q = self.data.qpos[rig.qadr].copy()
                reason = rig.agent.assign(Target(f.id, self._p_base(k, self.planner.estimate(f))), t, q)
                if reason is not None:  # not from here: maybe from the next stop; skipped if never
                    f.reason = reason
                    self._in_reach.remove(f.id)
                    continue
                f.status, f.arm = "active", k
                rig.apple = self.truth.get(f.id)
                break

    def _hints(self, rig: ArmRig) -> tuple[tuple[Hint | None, Hint | None], tuple[list[Hint], list[Hint]]]:
        """Where the arm expects its fruit in both images (estimated cameras, nominal kinematics), and where it
        expects the fruit still on the tree within ``NEIGHBOUR_M`` of it (the acquisition's constellation)."""
        from harvestvs.robot.kinematics import flange_pose

        agent = rig.agent
        assert agent.target is not None
        k = self.arms.index(rig)
        q = self.data.qpos[rig.qadr]
        T_c_b = inv_T(flange_pose(q) @ np.asarray(rig.calibration.eih.T_parent_cam))
        T_f_b = inv_T(np.asarray(rig.calibration.fixed.T_parent_cam))
        cams = ((rig.calibration.eih, T_c_b), (rig.calibration.fixed, T_f_b))

        def project(p_b: Array) -> list[Hint | None]:
            out: list[Hint | None] = []
            for cam, T in cams:
                x = T[:3, :3] @ p_b + T[:3, 3]
                uv = cam.project(x) if x[2] > 0.05 else None
                out.append(None if uv is None else (float(uv[0]), float(uv[1])))
            return out

        target = project(agent.target.p_b)
        around: tuple[list[Hint], list[Hint]] = ([], [])
        p_target = self.planner.estimate(self.planner.fruits[agent.target.id])
        for f in self.planner.fruits:
            if f.id == agent.target.id or f.status == "harvested":
                continue
            p_row = self.planner.estimate(f)
            if float(np.linalg.norm(p_row - p_target)) <= NEIGHBOUR_M:
                for c, uv in enumerate(project(self._p_base(k, p_row))):
                    if uv is not None:
                        around[c].append(uv)
        return (target[0], target[1]), around

    # -- the base ---------------------------------------------------------------------------------
    def _base(self, t: float) -> None:
        cfg = self.cfg
        if self.mode == "move":
            tau = min(1.0, (t - self._t_mode) / cfg.base_move_s)
            s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
            self.data.ctrl[self.base_act] = self._move_from + s * (self._move_to - self._move_from)
            if tau >= 1.0:
                self.mode, self._t_mode = "settle", t
        else:
            self.data.ctrl[self.base_act] = self._move_to

    def _episode(self, t: float) -> None:
        if self.mode == "settle" and t - self._t_mode >= self.cfg.settle_s and not any(r.agent.busy for r in self.arms):
            self._search(t)
            self.mode, self._t_mode = "work", t
        if self.mode != "work":
            return
        self._assign(t)
        if any(r.agent.busy for r in self.arms):
            return
        x0 = float(self._T_row_mobile()[0, 3])
        if any(self.planner.waiting_for(k, x0, self._in_reach) for k in range(2)):
            return
        if self.stop + 1 >= self.cfg.stops:
            for f in self.planner.fruits:  # never reached from any stop
                if f.status == "pending":
                    f.status, f.reason = "skipped", f.reason or "not_assigned"
            self.mode = "done"
            return
        self.stop += 1
        self._move_from = float(self.data.qpos[self.base_adr])
        self._move_to = self._move_from + self.cfg.stop_spacing
        self.store.secure(self.data, self._loose())  # nothing loose in the bin when the base drives off
        self.mode, self._t_mode = "move", t

    # -- stepping ---------------------------------------------------------------------------------
    def run(
        self,
        progress: Callable[[float], None] | None = None,
        recorder: Any = None,
        video_every: int = 100,
        clock: HarvestStageTimes | None = None,
    ) -> HarvestResult:
        """Step the episode to its end; ``clock`` (``benchmarks/``) accumulates the wall time of each stage."""
        cfg, d = self.cfg, self.data
        lap = clock.lap if clock is not None else _no_lap
        dt = cfg.gains.dt
        n_max = round(cfg.max_duration / dt)
        log: dict[str, list[Any]] = {k: [] for k in SERIES}
        phase_index = {p: i for i, p in enumerate(PHASES)}
        wall0 = time.perf_counter()
        k = 0
        for k in range(n_max + 1):
            t = k * dt
            lap("logging")
            self._episode(t)
            if self.mode == "done":
                break
            self._base(t)
            lap("episode, base, planner")
            errs, taus = [], []
            for rig in self.arms:
                agent = rig.agent
                frame = None
                if agent.sensing:
                    assert agent.target is not None and agent.record is not None
                    now = (agent.target.id, agent.record.attempts)
                    if rig.sensing != now:  # a new approach: point the camera pipeline at this fruit, afresh
                        apple = rig.apple if rig.apple is not None else 0
                        if cfg.sensor.source == "rendered":
                            hints, around = self._hints(rig)
                            rig.sensor.retarget(apple, hints, around)
                        else:
                            rig.sensor.retarget(apple)
                        rig.sensing = now
                    frame = rig.sensor.update(d, t)
                    if rig.apple is None and frame is not None and cfg.sensor.source == "projected":
                        frame = replace(frame, y=None, y_f=None)  # a false detection: nothing there to see
                lap("sensors")
                inp = ArmInput(t, d.qpos[rig.qsl].copy(), d.qvel[rig.vsl].copy(), frame, rig.cup.holding is not None)
                out = agent.step(inp)
                lap("arms (phase machines, controller, estimator, paths)")
                d.ctrl[rig.asl] = out.tau
                if out.vacuum != rig.cup.vacuum:
                    rig.cup.set_vacuum(d, out.vacuum)
                errs.append(out.image_error_px)
                taus.append(out.tau)
                if agent.record is None and agent.target is None and rig.apple is not None:
                    rig.apple = None
            self._sync_planner()
            lap("episode, base, planner")
            if k % cfg.log_every == 0:
                log["t"].append(t)
                log["base_x"].append(float(d.qpos[self.base_adr]))
                log["q"].append([d.qpos[r.qadr] for r in self.arms])
                log["tau"].append(taus)
                log["phase"].append([phase_index[r.agent.phase] for r in self.arms])
                log["image_error_px"].append(errs)
                log["vacuum"].append([r.cup.vacuum for r in self.arms])
                log["holding"].append([r.cup.holding is not None for r in self.arms])
                if progress is not None:
                    progress(self._progress(t))
            if recorder is not None and k % video_every == 0:
                recorder.frame(d, self)
            lap("logging")
            if self.mode in ("move", "settle"):
                self.store.follow(d)
                lap("stems, cups and the bin")
            if not self.wind.cfg.still:
                self.wind.apply(d, float(d.xpos[self._base_body, 0]), self.breaker.attached(d))
                lap("stems, cups and the bin")
            self._physics(lap)
            if k % 10 == 0:
                self.collisions.update(d, t)
                lap("collisions")
                if self.mode == "work":
                    self.store.update(d, t, self._loose())
                    lap("stems, cups and the bin")
            if not math.isfinite(d.qpos.sum()):  # NaN or inf somewhere: the physics diverged
                break
        t_end = k * dt
        if np.all(np.isfinite(d.qpos)):
            self._land(t_end)
        wall = time.perf_counter() - wall0
        series = {key: np.asarray(v, dtype=float) for key, v in log.items()}
        records = self._records()
        metrics = self._metrics(records, t_end, wall)
        events = sorted(e for r in self.arms for e in r.agent.events)
        return HarvestResult(cfg, series, records, events, metrics, list(self.collisions.log))

    def _land(self, t0: float) -> None:
        """After the episode: ``LAND_S`` more of physics (the arms following their paths, vacuum as it was), so an apple
        released at the very end lies in the bin before the inventory, instead of counting as dropped in mid-air
        (seen: projected seed 3, one apple in flight at the end)."""
        d, dt = self.data, self.cfg.gains.dt
        for j in range(round(LAND_S / dt)):
            t = t0 + j * dt
            for rig in self.arms:  # no phase changes: the records are final
                inp = ArmInput(t, d.qpos[rig.qadr].copy(), d.qvel[rig.vadr].copy(), None, rig.cup.holding is not None)
                d.ctrl[rig.act] = rig.agent.hold(inp)
            self._physics()

    def _physics(self, lap: Callable[[str], None] | None = None) -> None:
        """One control period of physics: ``substeps`` MuJoCo steps, each followed by the stems and the cups."""
        d, m = self.data, self.orchard.model
        lap = lap or _no_lap
        for _ in range(self.cfg.substeps):
            mujoco.mj_step(m, d)
            lap("physics")
            for i in self.breaker.update(d):
                self.wind.detached(i)
            for rig in self.arms:
                rig.cup.update(d)
            lap("stems, cups and the bin")

    def _progress(self, t: float) -> float:
        done = self.stop + (1.0 if self.mode == "done" else 0.5 if self.mode == "work" else 0.0)
        return min(1.0, max(done / self.cfg.stops, t / self.cfg.max_duration))

    def _sync_planner(self) -> None:
        """Planner fruit status from the agents' newly finished records (each record is read once)."""
        for k, rig in enumerate(self.arms):
            new = rig.agent.records[self._synced[k] :]
            self._synced[k] = len(rig.agent.records)
            for rec in new:
                f = self.planner.fruits[rec.fruit]
                T_w_b = self._T_row_base(k)  # the base has not moved since the pick
                if rec.outcome == "handed_over" and rec.p_b_found is not None and not f.found:
                    self.planner.hand_over(f, T_w_b[:3, :3] @ rec.p_b_found + T_w_b[:3, 3])
                    self._assigned_at = None
                    continue
                if f.status == "active":
                    f.status = "harvested" if rec.outcome == "harvested" else "skipped"
                    f.reason, f.attempts = rec.reason, rec.attempts
                if rec.p_b_seen is not None:
                    seen = T_w_b[:3, :3] @ rec.p_b_seen + T_w_b[:3, 3]
                    self._seen[(rec.arm, rec.fruit, rec.t_start)] = self._to_world(seen, self.stop)
                if rec.outcome == "harvested" and rec.p_b_sealed is not None:
                    self.planner.learn(f, T_w_b[:3, :3] @ rec.p_b_sealed + T_w_b[:3, 3])

    def close(self) -> None:
        for rig in self.arms:
            rig.sensor.close()

    # -- results ------------------------------------------------------------------------------------
    def _loose(self) -> Array:
        """Boolean per apple: off its stem and on no cup (truth)."""
        loose = ~self.breaker.attached(self.data)
        for rig in self.arms:
            if rig.cup.holding is not None:
                loose[rig.cup.holding] = False
        return loose

    def _in_bin(self) -> list[int]:
        """Apples lying in the bin now, the stored ones included (truth)."""
        o, d = self.orchard, self.data
        assert o.bin is not None
        T_mb_w = inv_T(self._T_world_mobile())
        attached = self.breaker.attached(d)
        out = []
        for i, a in enumerate(o.apples):
            p_w = self.store.position(i, d) if i in self.store.stored else d.body(a.body).xpos
            p = T_mb_w[:3, :3] @ p_w + T_mb_w[:3, 3]
            if not attached[i] and o.bin.contains(p):
                out.append(i)
        return out

    def _where(self, apple: int) -> dict[str, float]:
        """Where apple ``apple`` is now [m, mobile-base frame, the bin's frame] (truth)."""
        T_mb_w = inv_T(self._T_world_mobile())
        p = T_mb_w[:3, :3] @ self.data.body(self.orchard.apples[apple].body).xpos + T_mb_w[:3, 3]
        return {"x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2])}

    def _records(self) -> list[dict[str, Any]]:
        rows = []
        recs: list[PickRecord] = sorted((r for a in self.arms for r in a.agent.records), key=lambda r: r.t_start)
        for rec in recs:
            f = self.planner.fruits[rec.fruit]
            est = self._to_world(f.p_row, f.updated_at_stop)
            row: dict[str, Any] = {
                "fruit": rec.fruit, "arm": rec.arm, "outcome": rec.outcome, "reason": rec.reason,
                "attempts": rec.attempts, "t_start_s": rec.t_start, "t_end_s": rec.t_end,
                "cycle_s": rec.t_end - rec.t_start, "approach_rms_px": rec.approach_rms_px,
                "x_m": est[0], "y_m": est[1], "z_m": est[2], "stop": f.seen_at_stop,
            }  # fmt: skip
            for p in PHASES[1:]:
                row[f"{p.value}_s"] = rec.phase_s.get(p.value, 0.0)
            seen = self._seen.get((rec.arm, rec.fruit, rec.t_start), np.full(3, np.nan))
            row |= {"seen_x_m": seen[0], "seen_y_m": seen[1], "seen_z_m": seen[2]} | self._truth_row(f.id)
            rows.append(row)
        for f in self.planner.fruits:
            if f.status == "skipped" and not any(r.fruit == f.id for r in recs):
                est = self._to_world(f.p_row, f.updated_at_stop)
                rows.append({"fruit": f.id, "arm": -1 if f.arm is None else f.arm, "outcome": "skipped",
                             "reason": f.reason, "attempts": 0, "x_m": est[0], "y_m": est[1],
                             "z_m": est[2], "stop": f.seen_at_stop} | self._truth_row(f.id))  # fmt: skip
        return rows

    def _to_world(self, p_row: Array, stop: int) -> Array:
        """A point of the planner's row frame [m] in the world, through odometry's error at ``stop`` (truth: an estimate
        beside the truth in ``events.csv`` differs by the camera's error, not by the base's drift)."""
        T = self._T_world_row.get(stop)
        return np.asarray(p_row, float) if T is None else T[:3, :3] @ p_row + T[:3, 3]

    def _truth_row(self, fruit: int) -> dict[str, Any]:
        """The simulated apple behind a planner fruit and where it hung at the start (truth; -1 / NaN: none)."""
        i = self.truth.get(fruit)
        p = np.full(3, np.nan) if i is None else self._apple_p0[i]
        return {"apple": -1 if i is None else i, "true_x_m": p[0], "true_y_m": p[1], "true_z_m": p[2]}

    def _metrics(self, records: list[dict[str, Any]], sim_t: float, wall: float) -> dict[str, Any]:
        in_bin = self._in_bin()
        attached = self.breaker.attached(self.data)
        held = {r.cup.holding for r in self.arms if r.cup.holding is not None}
        off_stem = [i for i in range(len(attached)) if not attached[i]]
        dropped = [i for i in off_stem if i not in in_bin and i not in held]
        tried = [r for r in records if r["attempts"] > 0 and r["outcome"] != "handed_over"]  # a fruit counts once
        harvested_rows = [r for r in records if r["outcome"] == "harvested"]
        failures: Counter[str] = Counter()
        for rig in self.arms:
            for _, _, _, what, detail in rig.agent.events:
                if what == "failed":
                    failures[detail] += 1
        skipped: Counter[str] = Counter(r["reason"] for r in records if r["outcome"] == "skipped")
        attempted = len(tried)
        # in reach: the truth's geometric test, and any apple the machine did put in the bin (it was in reach, whatever
        # the test says: e.g. one that hangs just outside every stop's window, or that swung into reach)
        in_reach = len(set(self.in_reach) | set(in_bin))
        cycle = [r["cycle_s"] for r in harvested_rows]
        rms = np.array([r["approach_rms_px"] for r in harvested_rows], dtype=float)  # none for look and move
        per_arm = {
            f"arm{k}": {
                "harvested": sum(r["arm"] == k for r in harvested_rows),
                "cycle_time_s_mean": float(np.mean([r["cycle_s"] for r in harvested_rows if r["arm"] == k]))
                if any(r["arm"] == k for r in harvested_rows) else None,
            }
            for k in range(2)
        }  # fmt: skip
        col = self.collisions.summary()

        def err(prefix: str) -> float | None:  # median distance of an estimate to the apple behind it [m]
            e = [np.linalg.norm([r[f"{prefix}{c}_m"] - r[f"true_{c}_m"] for c in "xyz"]) for r in tried]
            e = [x for x in e if np.isfinite(x)]
            return float(np.median(e)) if e else None

        return {
            "apples_in_row": len(self.orchard.apples),
            "apples_detected": len(self.planner.fruits),
            "apples_in_reach": in_reach,
            "apples_attempted": attempted,
            "apples_unreachable": sum(r["attempts"] == 0 and r["reason"] == "unreachable" for r in records),
            "apples_harvested": len(in_bin),
            "apples_reported_harvested": len(harvested_rows),
            "success_rate": len(in_bin) / attempted if attempted else 0.0,
            "success_of_in_reach": len(in_bin) / in_reach if in_reach else None,
            "cycle_time_s_mean": float(np.mean(cycle)) if cycle else None,
            "cycle_time_s_median": float(np.median(cycle)) if cycle else None,
            "throughput_s_per_apple": sim_t / len(in_bin) if in_bin else None,
            "approach_rms_px_mean": float(np.nanmean(rms)) if np.isfinite(rms).any() else None,
            "fixed_camera_error_m_median": err(""),
            "eye_in_hand_error_m_median": err("seen_"),
            "failures": dict(failures),
            "skipped": dict(skipped),
            "dropped_outside_bin": len(dropped),
            "dropped_apples": [{"apple": i} | self._where(i) for i in dropped],
            "collisions": {k: v for k, v in col.items() if k != "min_arm_arm_distance_m"},
            "collisions_total": int(sum(v for k, v in col.items() if k != "min_arm_arm_distance_m")),
            "min_arm_arm_distance_m": col["min_arm_arm_distance_m"],
            "seal_losses": sum(r.cup.seal_losses for r in self.arms),
            "per_arm": per_arm,
            "stops": self.stop + 1,
            "detections_per_stop": self.detections_per_stop,
            "episode_sim_s": sim_t,
            "finished": self.mode == "done",
            "wall_time_s": wall,
            "realtime_factor": sim_t / wall if wall > 0 else None,
        }  # fmt: skip


HARVEST_KEYS = frozenset({"pick", "stops", "stop_spacing"})
"""Top-level keys only a harvest config has (how ``run`` and ``sweep`` tell one from a tracking run's)."""
HARVEST_METRICS = (
    "apples_in_reach", "apples_attempted", "apples_harvested", "success_rate", "success_of_in_reach",
    "cycle_time_s_mean", "throughput_s_per_apple", "approach_rms_px_mean", "collisions_total", "dropped_outside_bin",
    "min_arm_arm_distance_m", "fixed_camera_error_m_median", "eye_in_hand_error_m_median", "episode_sim_s", "wall_time_s",
)  # fmt: skip
"""The scalar metrics of an episode (a harvest sweep's ``results.csv`` columns)."""


def is_harvest(data: dict[str, Any]) -> bool:
    """Whether a config table is a harvest's (it has a ``[pick]`` table or ``stops``)."""
    return bool(HARVEST_KEYS & set(data))


def run_harvest(
    cfg: HarvestConfig,
    progress: Callable[[float], None] | None = None,
    video: Path | None = None,
    video_fps: float = 10.0,
) -> HarvestResult:
    """Build and run one episode; ``video`` writes an mp4 of the chase camera and the arms' cameras."""
    ep = HarvestEpisode(cfg)
    recorder = None
    if video is not None:
        from harvestvs.trials.video import HarvestVideo

        recorder = HarvestVideo(ep.orchard, Path(video), fps=video_fps)
    try:
        return ep.run(progress, recorder, max(1, round(1.0 / (video_fps * cfg.gains.dt))))
    finally:
        ep.close()
        if recorder is not None:
            recorder.close()


__all__ = ["HarvestConfig", "HarvestEpisode", "HarvestResult", "harvest_scene", "run_harvest"]
