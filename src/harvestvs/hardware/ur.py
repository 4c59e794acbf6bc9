"""A UR arm over ur_rtde (the ``ur`` extra) behind :class:`~harvestvs.hardware.interfaces.Arm`.

Two modes:

- ``torque`` (e-Series, PolyScope >= 5.23): ``directTorque`` at 500 Hz. The robot compensates gravity itself, so
  the command is the controller's torque minus its own nominal gravity term, ``tau - g_hat(q)``; the friction
  compensation scales (viscous, Coulomb) are configurable;
- ``velocity`` (any UR, CB3 included): ``speedJ`` with the controller's joint-velocity reference ``dq_r``.

Each period :meth:`URArm.read` reads the joints, the robot's and the safety mode (a protective or emergency stop
makes the state not ``ok``: the safety layer stops); :meth:`URArm.send` sends and waits for the period with
``initPeriod`` / ``waitPeriod`` (a period that took longer counts as an overrun). The RTDE watchdog is set to
half the control rate and kicked every period. :meth:`URArm.brake` stops (``stopJ``/``speedStop``) and ends the
script. There is no simulator behind ur_rtde here: the adapter is kept thin and everything above it is tested
through the twin's :class:`~harvestvs.sim.twin_io.SimArm`.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from harvestvs.hardware.interfaces import ArmMode, HardwareError, JointState
from harvestvs.transforms import Array

RTDE_PORT = 30004
CONNECT_TIMEOUT_S = 2.0
SAFETY_NORMAL = (1, 2)
"""``getSafetyMode``: 1 normal, 2 reduced; anything else (protective stop 3, recovery, violation, fault, ...)
stops the drive."""
ROBOT_RUNNING = 7
"""``getRobotMode``: 7 running."""


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """ur_rtde's C++ prints its own connection errors on stderr; the adapter says it in one line instead."""
    fd = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(fd, 2)
        os.close(fd)


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Raise :class:`HardwareError` in one line unless a UR controller accepts RTDE connections at ``address``."""
    try:
        with socket.create_connection((address, RTDE_PORT), timeout=timeout):
            pass
    except OSError as err:
        raise HardwareError(
            f"no UR controller answers at {address} (RTDE port {RTDE_PORT}: {err.strerror or err})"
        ) from None


class URArm:
    """A UR over RTDE (module docstring). ``gravity(q)``: the nominal gravity torques [N m] removed in torque mode."""

    def __init__(
        self,
        address: str,
        mode: ArmMode = "torque",
        dt: float = 2e-3,
        gravity: Callable[[Array], Array] | None = None,
        viscous_scale: tuple[float, ...] = (0.9, 0.9, 0.8, 0.9, 0.9, 0.9),
        coulomb_scale: tuple[float, ...] = (0.8, 0.8, 0.7, 0.8, 0.8, 0.8),
        acceleration: float = 2.0,
    ) -> None:
        check_reachable(address)
        try:
            import rtde_control
            import rtde_receive
        except ImportError as err:
            raise ImportError(f"a UR arm needs ur_rtde ({err}): pip install 'harvestvs[ur]'") from None
        if mode == "torque" and gravity is None:
            raise ValueError("torque mode needs the nominal gravity model (the robot adds its own)")
        self.address, self.mode, self.dt = address, mode, float(dt)
        self.gravity, self.acceleration = gravity, float(acceleration)
        self.viscous, self.coulomb = list(viscous_scale), list(coulomb_scale)
        try:
            with _quiet_stderr():
                self.rx: Any = rtde_receive.RTDEReceiveInterface(address, 1.0 / self.dt)
                self.ctl: Any = rtde_control.RTDEControlInterface(address, 1.0 / self.dt)
        except RuntimeError as err:
            raise HardwareError(
                f"the UR controller at {address} refused RTDE control: {' '.join(str(err).split())}"
            ) from None
        self.ctl.setWatchdog(0.5 / self.dt)
        self.overruns = 0
        self._t_start: Any = None
        self._t_read = time.perf_counter()
        self._q = np.zeros(6)
        self._braked = False

    def read(self) -> JointState:
        self._t_start = self.ctl.initPeriod()
        self._t_read = time.perf_counter()
        q, dq = np.asarray(self.rx.getActualQ(), float), np.asarray(self.rx.getActualQd(), float)
        self._q = q
        safety, mode = int(self.rx.getSafetyMode()), int(self.rx.getRobotMode())
        ok, why = True, ""
        if self.rx.isProtectiveStopped() or self.rx.isEmergencyStopped() or safety not in SAFETY_NORMAL:
            ok, why = False, f"UR safety mode {safety} (protective or emergency stop)"
        elif mode != ROBOT_RUNNING:
            ok, why = False, f"UR robot mode {mode} (not running)"
        return JointState(float(self.rx.getTimestamp()), q, dq, ok, why)

    def send(self, tau: Array, dq_r: Array) -> None:
        if not self._braked:
            if self.mode == "torque":
                assert self.gravity is not None
                cmd = np.asarray(tau, float) - self.gravity(self._q)
                self.ctl.directTorque(cmd.tolist(), self.viscous, self.coulomb)
            else:
                self.ctl.speedJ(np.asarray(dq_r, float).tolist(), self.acceleration, self.dt)
            self.ctl.kickWatchdog()
        if time.perf_counter() - self._t_read > self.dt:  # the whole period's work, read to send
            self.overruns += 1
        self.ctl.waitPeriod(self._t_start)

    def brake(self) -> None:
        if self._braked:
            return
        self._braked = True
        if self.mode == "velocity":
            self.ctl.speedStop(5.0)
        else:
            self.ctl.stopJ(5.0)
        self.ctl.stopScript()

    def close(self) -> None:
        with contextlib.suppress(RuntimeError):
            self.brake()
            self.ctl.disconnect()
            self.rx.disconnect()
