"""harvestvs: hybrid, uncalibrated, adaptive visual-servoing tracking control for fruit harvesting.

Data flows one way: scene -> sensors -> perception -> controller -> actuators -> physics.
The controller side (:mod:`harvestvs.camera`, :mod:`harvestvs.robot`, :mod:`harvestvs.servo`)
never imports MuJoCo; :mod:`harvestvs.sim` is the digital twin.
"""

from harvestvs import _gl, _numba_cache

_gl.configure()
_numba_cache.configure()  # before any kernel module compiles or loads its cache

__version__ = "0.1.0"

from harvestvs.experiments.results import RunResult, load_run  # noqa: E402  (after the GL setup)

__all__ = ["RunResult", "__version__", "load_run"]
