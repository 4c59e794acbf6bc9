"""The two interfaces the drive loop talks to: an arm and a pair of RGB-D cameras.

The twin implements both (:mod:`harvestvs.sim.twin_io`), so everything above them is tested in simulation;
:mod:`~harvestvs.hardware.ur` and :mod:`~harvestvs.hardware.realsense` implement them on hardware.
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Protocol

from harvestvs.camera import Intrinsics
from harvestvs.perception.frames import FramePair
from harvestvs.transforms import Array

ArmMode = Literal["torque", "velocity"]


class HardwareError(RuntimeError):
    """A device that does not answer or refuses: the message is one line for the operator."""


class JointState(NamedTuple):
    """The arm at ``t`` [s] (the arm's clock): joints ``q`` [rad], rates ``dq`` [rad/s]; ``ok`` False when the arm
    reports a protective or emergency stop, or is not in a mode that accepts commands (``why`` says which)."""

    t: float
    q: Array
    dq: Array
    ok: bool = True
    why: str = ""


class Arm(Protocol):
    """One control period: :meth:`read` the state, then :meth:`send` the command, which returns at the end of the
    period (a real arm waits for its clock; the twin steps its physics)."""

    dt: float
    """Control period [s]."""
    mode: ArmMode
    """``torque``: ``send`` applies ``tau`` (full rigid-body torques; an arm that compensates gravity itself
    subtracts its own gravity term); ``velocity``: ``send`` streams ``dq_r``."""

    def read(self) -> JointState: ...

    def send(self, tau: Array, dq_r: Array) -> None: ...

    def brake(self) -> None:
        """Stop and hold with the arm's own means (brakes, protective stop); no command moves it after this."""

    def close(self) -> None: ...


class CameraSource(Protocol):
    """Both cameras: :meth:`poll` returns the capture that became available by ``t`` [s], or None."""

    nominal: dict[str, tuple[Intrinsics, float]]
    """Per camera (``eih``, ``fixed``) the intrinsics and the depth unit [m] the device reports: the *nominal*
    values the controller starts from (empty: the config's)."""
    dropped: int
    """Frames the cameras dropped so far (gaps in their frame counters)."""

    def poll(self, t: float) -> FramePair | None: ...

    def close(self) -> None: ...
