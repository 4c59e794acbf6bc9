"""Two RealSense cameras on pyrealsense2 (the ``realsense`` extra): live devices, ``.db3`` recordings and the writer
that makes one from any :class:`~harvestvs.perception.frames.FramePair` (the twin's rendered frames included).

A recording holds one device with two sensors, ``eye_in_hand`` (stream index 0) and ``fixed`` (index 1), each a
``rgb8`` colour and a ``z16`` depth stream aligned to it (same size and intrinsics), with the device's depth unit
and the colour intrinsics each camera reports. It is written through ``rs.software_device`` + ``rs.recorder`` and
read through ``rs.pipeline`` (``enable_device_from_file``, not real time: no frame is skipped), like any
recording of the SDK. Live, each camera is its own device (``realsense:EIH_SERIAL,FIXED_SERIAL``): colour and
depth at 30 Hz, depth aligned to colour (``rs.align``), the intrinsics and depth unit read from the device (the
*nominal* values the controller starts from), device timestamps on the host clock, and dropped frames counted from
gaps in the frame counters.

Depth becomes metres as ``z16 * unit`` in float32, so a frame written and read back is bit for bit the one written
when its depth was already whole units (the twin quantizes to 1 mm as the device does).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.hardware.interfaces import HardwareError
from harvestvs.perception.frames import FramePair, RGBDFrame

SENSORS = ("eye_in_hand", "fixed")
"""The recording's sensor names; their streams have index 0 and 1."""
CAMERA_KEYS = ("eih", "fixed")


def _rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        raise ImportError(
            f"RealSense cameras need pyrealsense2 ({err}): pip install 'harvestvs[realsense]' "
            "(and Debian's libusb-1.0-0 for live devices)"
        ) from None
    return rs


def _intrinsics(rs: Any, intr: Intrinsics) -> Any:
    k = rs.intrinsics()
    k.width, k.height = int(intr.width), int(intr.height)
    k.fx, k.fy, k.ppx, k.ppy = float(intr.fu), float(intr.fv), float(intr.u0), float(intr.v0)
    k.model, k.coeffs = rs.distortion.none, [0.0] * 5
    return k


def _from_rs(k: Any) -> Intrinsics:
    return Intrinsics(fu=k.fx, fv=k.fy, u0=k.ppx, v0=k.ppy, width=k.width, height=k.height)


class RealSenseRecorder:
    """Write captures of both cameras into a ``.db3`` recording (module docstring). ``intrinsics``: what each
    camera reports (``eih``, ``fixed``); ``depth_unit`` [m]."""

    def __init__(self, path: str | Path, intrinsics: dict[str, Intrinsics], depth_unit: float = 1e-3, fps: int = 30):
        rs = _rs()
        self.rs, self.path, self.depth_unit = rs, Path(path), float(depth_unit)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self.path.unlink()  # the recorder appends to an existing file
        self.device = rs.software_device()
        if not self.device.supports(rs.camera_info.serial_number):
            self.device.register_info(rs.camera_info.serial_number, "harvestvs-twin")
        self.sensors: list[Any] = []
        self.profiles: list[tuple[Any, Any]] = []
        self.sizes: list[tuple[int, int]] = []
        uid = 0
        for index, (name, key) in enumerate(zip(SENSORS, CAMERA_KEYS, strict=True)):
            intr = intrinsics[key]
            sensor = self.device.add_sensor(name)
            sensor.add_read_only_option(rs.option.depth_units, self.depth_unit)
            pair = []
            for kind, fmt, bpp in ((rs.stream.color, rs.format.rgb8, 3), (rs.stream.depth, rs.format.z16, 2)):
                st = rs.video_stream()
                st.type, st.index, st.uid, st.fps, st.bpp, st.fmt = kind, index, uid, fps, bpp, fmt
                st.width, st.height, st.intrinsics = int(intr.width), int(intr.height), _intrinsics(rs, intr)
                pair.append(sensor.add_video_stream(st).as_video_stream_profile())
                uid += 1
            self.sensors.append(sensor)
            self.profiles.append((pair[0], pair[1]))
            self.sizes.append((int(intr.width), int(intr.height)))
        self.recorder = rs.recorder(str(self.path), self.device)
        for sensor, (color, depth) in zip(self.sensors, self.profiles, strict=True):
            sensor.open([color, depth])
            sensor.start(lambda f: None)
        self.written = 0

    def _push(self, sensor: Any, profile: Any, pixels: np.ndarray, bpp: int, t: float, number: int) -> None:
        f = self.rs.software_video_frame()
        f.pixels, f.bpp, f.stride = np.ascontiguousarray(pixels), bpp, pixels.shape[1] * bpp
        f.timestamp, f.domain, f.frame_number, f.profile = (
            t * 1e3,
            self.rs.timestamp_domain.hardware_clock,
            number,
            profile,
        )
        if bpp == 2:
            f.depth_units = self.depth_unit
        sensor.on_video_frame(f)

    def write(self, pair: FramePair) -> None:
        """One capture (a camera whose frame is None writes nothing for it: a dropped frame)."""
        for k, frame in enumerate((pair.eih, pair.fixed)):
            if frame is None:
                continue
            if frame.size != self.sizes[k]:
                raise ValueError(f"{SENSORS[k]}: frame is {frame.size}, the recording's stream {self.sizes[k]}")
            z = np.rint(np.asarray(frame.depth, np.float64) / self.depth_unit)
            z[(z > 65535) | ~np.isfinite(z) | (z < 0)] = 0
            color, depth = self.profiles[k]
            self._push(self.sensors[k], color, frame.rgb, 3, pair.t_capture, pair.number)
            self._push(self.sensors[k], depth, z.astype(np.uint16), 2, pair.t_capture, pair.number)
        self.written += 1

    def close(self) -> None:
        if self.recorder is None:
            return
        for sensor in self.sensors:
            sensor.stop()
            sensor.close()
        self.recorder = None  # the file is complete once the recorder is released
        self.sensors.clear()


def _depth_m(rs_depth: Any) -> np.ndarray:
    return np.asanyarray(rs_depth.get_data()).astype(np.float32) * np.float32(rs_depth.get_units())


class RealSensePlayback:
    """A ``.db3`` recording of both cameras as a :class:`~harvestvs.hardware.interfaces.CameraSource`: captures
    are delivered at their recorded time after the first (plus ``latency_s``) on the loop's clock."""

    def __init__(self, path: str | Path, latency_s: float = 0.0) -> None:
        rs = _rs()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such recording")
        self.rs, self.latency = rs, float(latency_s)
        self.pipe = rs.pipeline()
        cfg = rs.config()
        cfg.enable_device_from_file(str(self.path), repeat_playback=False)
        try:
            profile = self.pipe.start(cfg)
        except RuntimeError as err:
            raise HardwareError(f"{self.path}: not a RealSense recording ({err})") from None
        device = profile.get_device()
        device.as_playback().set_real_time(False)
        self.nominal: dict[str, tuple[Intrinsics, float]] = {}
        streams = {}
        for s in device.query_sensors():
            name = s.get_info(rs.camera_info.name)
            unit = s.get_option(rs.option.depth_units) if s.supports(rs.option.depth_units) else 1e-3
            for p in s.get_stream_profiles():
                if p.stream_type() == rs.stream.color:
                    streams[p.stream_index()] = name
                    key = CAMERA_KEYS[SENSORS.index(name)] if name in SENSORS else CAMERA_KEYS[min(p.stream_index(), 1)]
                    self.nominal[key] = (_from_rs(p.as_video_stream_profile().get_intrinsics()), float(unit))
        if sorted(self.nominal) != sorted(CAMERA_KEYS):
            self.pipe.stop()
            raise HardwareError(
                f"{self.path}: needs an eye_in_hand and a fixed camera, found {sorted(streams.values())}"
            )
        self.dropped = 0
        self._last_number = [-1, -1]
        self._t0: float | None = None
        self._ahead: FramePair | None = None
        self._ended = False

    def _read(self) -> FramePair | None:
        ok, fs = self.pipe.try_wait_for_frames(2000)
        if not ok:
            self._ended = True
            return None
        got: dict[int, dict[str, Any]] = {0: {}, 1: {}}
        stamp, number = None, 0
        for f in fs:
            p = f.get_profile()
            idx = p.stream_index()
            got[idx]["rgb" if p.stream_type() == self.rs.stream.color else "depth"] = f
            stamp = f.get_timestamp() if stamp is None else min(stamp, f.get_timestamp())
            number = max(number, f.get_frame_number())
        t = (stamp or 0.0) * 1e-3
        if self._t0 is None:
            self._t0 = t
        t -= self._t0
        frames: list[RGBDFrame | None] = []
        for k in (0, 1):
            g = got[k]
            if "rgb" in g and "depth" in g:
                n = g["rgb"].get_frame_number()
                if self._last_number[k] >= 0 and n > self._last_number[k] + 1:
                    self.dropped += n - self._last_number[k] - 1
                self._last_number[k] = n
                rgb = np.asanyarray(g["rgb"].get_data()).copy()
                frames.append(RGBDFrame(rgb, _depth_m(g["depth"].as_depth_frame()), None, t, SENSORS[k]))
            else:
                frames.append(None)
        return FramePair(t, frames[0], frames[1], int(number))

    def poll(self, t: float) -> FramePair | None:
        if self._ahead is None and not self._ended:
            self._ahead = self._read()
        if self._ahead is not None and t + 1e-9 >= self._ahead.t_capture + self.latency:
            out, self._ahead = self._ahead, None
            return out
        return None

    def frames(self) -> list[FramePair]:
        """Every capture left in the recording, in order (for tools and tests)."""
        out: list[FramePair] = []
        while True:
            pair = self._ahead or self._read()
            self._ahead = None
            if pair is None:
                return out
            out.append(pair)

    @property
    def ended(self) -> bool:
        return self._ended and self._ahead is None

    def close(self) -> None:
        if self.pipe is not None:
            try:
                self.pipe.stop()
            except RuntimeError:
                pass
            self.pipe = None


class RealSenseLive:
    """Two live RealSense devices (eye-in-hand, fixed) as a :class:`~harvestvs.hardware.interfaces.CameraSource`."""

    def __init__(self, serials: tuple[str, str] | None = None, size: tuple[int, int] = (640, 480), fps: int = 30):
        rs = _rs()
        self.rs = rs
        found = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if serials is None:
            if len(found) < 2:
                raise HardwareError(
                    f"needs two RealSense cameras (eye-in-hand, fixed), found {len(found)}"
                    + (f" ({', '.join(found)})" if found else "")
                    + "; name them as --camera realsense:EIH_SERIAL,FIXED_SERIAL"
                )
            serials = (found[0], found[1])
        missing = [s for s in serials if s not in found]
        if missing:
            raise HardwareError(f"no RealSense camera with serial {', '.join(missing)} (connected: {found or 'none'})")
        self.pipes, self.nominal, self.align = [], {}, rs.align(rs.stream.color)
        for key, serial in zip(CAMERA_KEYS, serials, strict=True):
            pipe, cfg = rs.pipeline(), rs.config()
            cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.color, size[0], size[1], rs.format.rgb8, fps)
            cfg.enable_stream(rs.stream.depth, size[0], size[1], rs.format.z16, fps)
            prof = pipe.start(cfg)
            intr = prof.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            unit = prof.get_device().first_depth_sensor().get_depth_scale()
            self.nominal[key] = (_from_rs(intr), float(unit))
            self.pipes.append(pipe)
        self.dropped = 0
        self._last = [-1, -1]
        self._latest: list[tuple[float, RGBDFrame] | None] = [None, None]
        self._offset: float | None = None
        self._count = 0

    def poll(self, t: float) -> FramePair | None:
        if self._offset is None:  # the loop's clock against the host's, at the first poll (the loop runs in real time)
            self._offset = time.time() - t
        for k, pipe in enumerate(self.pipes):
            fs = pipe.poll_for_frames()
            if not fs:
                continue
            fs = self.align.process(fs)
            color, depth = fs.get_color_frame(), fs.get_depth_frame()
            if not color or not depth:
                continue
            n = color.get_frame_number()
            if self._last[k] >= 0 and n > self._last[k] + 1:
                self.dropped += n - self._last[k] - 1
            self._last[k] = n
            tc = color.get_timestamp() * 1e-3 - self._offset  # global time domain: the host clock [s], on the loop's
            frame = RGBDFrame(np.asanyarray(color.get_data()).copy(), _depth_m(depth), None, tc, SENSORS[k])
            self._latest[k] = (tc, frame)
        a, b = self._latest
        if a is None or b is None:
            return None
        self._latest = [None, None]
        self._count += 1
        return FramePair(min(a[0], b[0]), a[1], b[1], self._count)

    def close(self) -> None:
        for pipe in self.pipes:
            pipe.stop()
        self.pipes.clear()
