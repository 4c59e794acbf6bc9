"""harvestvs: hybrid, uncalibrated, adaptive visual-servoing tracking control for fruit harvesting.

Data flows one way: scene -> sensors -> perception -> controller -> actuators -> physics.
The controller side (:mod:`harvestvs.camera`, :mod:`harvestvs.robot`, :mod:`harvestvs.servo`,
:mod:`harvestvs.estimation`) never imports MuJoCo nor configures OpenGL; :mod:`harvestvs.sim` is the digital twin
(it picks the headless OpenGL backend when it is first imported).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from harvestvs import _numba_cache

_numba_cache.configure()  # before any kernel module compiles or loads its cache: numba's cache directory only

__version__ = "0.1.0"

if TYPE_CHECKING:
    from harvestvs.batches.rundir import load_run
    from harvestvs.trials.results import RunResult

__all__ = ["RunResult", "__version__", "load_run"]


def __getattr__(name: str) -> Any:
    """``harvestvs.load_run`` and ``harvestvs.RunResult``, imported on first use (not with the controller side)."""
    if name == "load_run":
        from harvestvs.batches.rundir import load_run

        return load_run
    if name == "RunResult":
        from harvestvs.trials.results import RunResult

        return RunResult
    raise AttributeError(f"module 'harvestvs' has no attribute {name!r}")
