"""The hardware edge: what stands between the controller and a real arm and real cameras.

- :mod:`~harvestvs.hardware.interfaces`: the arm and camera-source interfaces the drive loop talks to (the twin
  implements them in :mod:`harvestvs.sim.twin_io`);
- :mod:`~harvestvs.hardware.safety`: the safety layer between controller and arm;
- :mod:`~harvestvs.hardware.drive`: the loop of ``harvestvs drive``;
- :mod:`~harvestvs.hardware.realsense` (the ``realsense`` extra) and :mod:`~harvestvs.hardware.ur` (the ``ur``
  extra): pyrealsense2 cameras and recordings, a UR arm over ur_rtde. Imported only when asked for.

No MuJoCo here, and nothing of this is imported by the controller side.
"""
