"""Wind along the fruit wall: gusts that sway the twigs the apples hang from, so the apples swing on their stems.

A gusty wind of mean speed ``U`` [m/s] has a speed ``u(t) = U (1 + I g(t))``, ``g`` a unit Ornstein-Uhlenbeck
process (a first-order gust spectrum with corner ``gust_hz``; each tree sees a mix of the row's common gust and its
own, correlation ``ROW_CORRELATION``), from a direction that wanders by ``direction_sway_deg`` (a slower process,
``DIRECTION_HZ``). Each twig is a damped oscillator at its own frequency ``f`` (drawn in ``twig_hz``), driven by the
gusts' drag beyond the mean (a steady lean is left out, so a twig starts where it hangs)::

    x'' + 2 zeta w x' + w^2 x = w^2 c (u|u| - U^2) e(t),   w = 2 pi f,   zeta = TWIG_DAMPING

with ``c`` [m per (m/s)^2] the twig's compliance and ``e`` the wind's horizontal direction; a tenth of it goes up and
down. The twig is each apple's MuJoCo anchor (a mocap body), so the apple swings on its stem at the stem's own
frequency on top of the twig's. Only twigs within ``ACTIVE_M`` of the base move (fading out over ``FADE_M``): the
apples farther away keep hanging still and asleep, which costs nothing and changes nothing at the stops.

While the wind blows, an apple on its stem does not touch the wall's structure (branches, wires, posts, trunks):
in the twin a twig moves while the wood around it stays put, where a real twig and its branch sway together, and a
twig pressing its apple into a branch that does not give loaded the stem to 20-78 N (gusty wind alone shook 13
apples off in 4 x 60 s near the base, 4 without these contacts; docs/DECISIONS.md, record 33). Once off its stem
(picked, or shaken off) it touches them again (:meth:`Wind.detached`).

Not modelled: the branches bend as one (each twig moves on its own, and a pull does not shake the neighbours), and
direct drag on the fruit (at 3 m/s a 0.2 kg apple feels ~0.01 N, nothing beside its twig's motion). A twig is a mocap
body, whose velocity MuJoCo takes as zero, so the stem's weld damps the apple's motion with its twig as if the apple
slid off the stem (~2 m v / 5 ms: 20-25 N at a strong gust's peak speed); that shakes off the rest (a twig as a body
on springs would not).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from harvestvs.sim.scene import APPLE_BITS, WORLD_BITS, Orchard
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields

ROW_CORRELATION = 0.6
"""Share of a tree's gust that is the row's common gust (the rest its own)."""
DIRECTION_HZ = 0.05
"""Corner frequency of the wind direction's wander [Hz]."""
TWIG_DAMPING = 0.12
"""Damping ratio of a twig's sway (wood and leaves: 0.05-0.2)."""
ACTIVE_M, FADE_M = 2.5, 1.0
"""Twigs within ``ACTIVE_M`` [m] of the base along the row sway; over the next ``FADE_M`` their sway fades out."""

WindPreset = Literal["calm", "breeze", "gusty"]
PRESETS: dict[str, dict[str, float | tuple[float, float]]] = {
    "calm": {"mean_speed": 0.0, "gust_intensity": 0.0, "gust_hz": 0.5, "direction_deg": 90.0,
             "direction_sway_deg": 0.0, "twig_hz": (0.3, 1.0), "compliance": 0.0},
    "breeze": {"mean_speed": 3.0, "gust_intensity": 0.3, "gust_hz": 0.5, "direction_deg": 90.0,
               "direction_sway_deg": 20.0, "twig_hz": (0.3, 1.0), "compliance": 0.0015},
    "gusty": {"mean_speed": 7.0, "gust_intensity": 0.4, "gust_hz": 1.0, "direction_deg": 90.0,
              "direction_sway_deg": 40.0, "twig_hz": (0.5, 1.5), "compliance": 0.00038},
}  # fmt: skip
"""``calm``: today's still orchard. ``breeze`` (a light breeze, Beaufort 2-3): the apples sway a few cm at 0.3-1 Hz.
``gusty`` (a moderate breeze with gusts, Beaufort 4): up to ~10 cm at up to 1.5 Hz. The levels are the ones this
project's issue 29 asks for (reported orchard fruit motion); the compliances are set so the twigs' sway meets them
(measured in ``tests/test_wind.py`` and docs/harvest.md), not fitted to a field record."""


@dataclass(frozen=True)
class WindConfig:
    """The wind of a harvest (module docstring): a preset and, optionally, its parts."""

    preset: WindPreset = "calm"
    """``calm`` (no wind: today's orchard), ``breeze`` or ``gusty``; the keys below override its parts."""
    mean_speed: float | None = bounded(None, ge=0, le=30)
    """Mean wind speed ``U`` [m/s]."""
    gust_intensity: float | None = bounded(None, ge=0, le=1)
    """Turbulence intensity ``I``: the gusts' standard deviation over the mean speed."""
    gust_hz: float | None = bounded(None, gt=0, le=10)
    """Corner frequency of the gust spectrum [Hz]."""
    direction_deg: float | None = bounded(None, ge=-360, le=360)
    """Mean direction the wind blows toward [deg in the row frame: 90 = from the aisle into the wall]."""
    direction_sway_deg: float | None = bounded(None, ge=0, le=180)
    """Standard deviation of the direction's wander [deg]."""
    twig_hz: tuple[float, float] | None = None
    """Range [Hz] the twigs' sway frequencies are drawn from (uniform), e.g. ``[0.3, 1.0]``."""
    compliance: float | None = bounded(None, ge=0, le=1)
    """Twig compliance ``c`` [m per (m/s)^2]: the static sway for a unit of ``u|u|`` beyond the mean."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise FieldError("WindConfig", "preset", f"must be one of {sorted(PRESETS)}, got {self.preset!r}")
        check_fields(self)
        if self.twig_hz is not None:
            lo, hi = (float(v) for v in self.twig_hz)
            if not (0 < lo <= hi <= 10):
                raise FieldError(
                    "WindConfig", "twig_hz", f"must be [lo, hi] with 0 < lo <= hi <= 10 Hz, got {self.twig_hz}"
                )

    def value(self, key: str) -> float:
        """A scalar part of the wind: the key's value where set, else the preset's."""
        v = getattr(self, key)
        out = PRESETS[self.preset][key] if v is None else v
        assert not isinstance(out, tuple)
        return float(out)

    @property
    def twig_range(self) -> tuple[float, float]:
        """The twigs' frequency range [Hz]: ``twig_hz`` where set, else the preset's."""
        v = PRESETS[self.preset]["twig_hz"] if self.twig_hz is None else self.twig_hz
        assert isinstance(v, tuple | list)
        return float(v[0]), float(v[1])

    @property
    def still(self) -> bool:
        """No twig moves (no wind, or no compliance)."""
        return self.value("mean_speed") == 0.0 or self.value("compliance") == 0.0


class Wind:
    """Sways the twigs of ``orchard``'s apples (module docstring); ``dt`` [s] the step it is applied at."""

    def __init__(self, cfg: WindConfig, orchard: Orchard, dt: float, rng: np.random.Generator) -> None:
        self.cfg, self.dt, self.rng = cfg, dt, rng
        self.preset = cfg.preset
        """The preset the wind's parts start from (``WindConfig.value``)."""
        m = orchard.model
        self.mocap = np.array([m.body_mocapid[m.body(a.anchor).id] for a in orchard.apples], dtype=int)
        self.rest = np.array([m.body_pos[m.body(a.anchor).id] for a in orchard.apples], dtype=float).reshape(-1, 3)
        n = len(self.mocap)
        self.U = cfg.value("mean_speed")
        self.intensity = cfg.value("gust_intensity")
        self.c = cfg.value("compliance")
        lo, hi = (float(v) for v in cfg.twig_hz) if cfg.twig_hz is not None else cfg.twig_range
        self.w = 2 * np.pi * rng.uniform(lo, hi, n)
        """Each twig's angular frequency [rad/s]."""
        x_tree = np.round(self.rest[:, 0] / 0.9)  # trees ~0.9 m apart: apples of one tree share its gust
        self._tree = np.unique(x_tree, return_inverse=True)[1]
        self._a_g = float(np.exp(-2 * np.pi * cfg.value("gust_hz") * dt))
        self._a_d = float(np.exp(-2 * np.pi * DIRECTION_HZ * dt))
        self.g_common, self.g_tree = 0.0, rng.standard_normal(int(self._tree.max()) + 1 if n else 0)
        self.g_dir = 0.0
        self.x = np.zeros((n, 2))
        """Each twig's sway (along the wind, vertical) [m]."""
        self.v = np.zeros((n, 2))
        self.model = m
        self.meshes = [
            [g for g in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]) if m.geom_contype[g] == APPLE_BITS[0]]
            for b in (m.body(a.body).id for a in orchard.apples)
        ]  # fmt: skip
        """Per apple, its geoms that touch the wall's structure (module docstring)."""
        if not cfg.still:
            for geoms in self.meshes:
                m.geom_conaffinity[geoms] = APPLE_BITS[1] & ~WORLD_BITS[0]  # on the stem: the arms and cups only

    def detached(self, apple: int) -> None:
        """Apple ``apple`` came off its stem: it touches the wall's structure again."""
        self.model.geom_conaffinity[self.meshes[apple]] = APPLE_BITS[1]

    def speed_direction(self) -> tuple[Array, float]:
        """The gust speed each twig feels now [m/s] (n,) and the wind's direction [rad, row frame]."""
        g = np.sqrt(ROW_CORRELATION) * self.g_common + np.sqrt(1 - ROW_CORRELATION) * self.g_tree[self._tree]
        theta = np.deg2rad(
            float(self.cfg.value("direction_deg")) + float(self.cfg.value("direction_sway_deg")) * self.g_dir
        )
        return self.U * (1.0 + self.intensity * g), float(theta)

    def _advance(self) -> float:
        """One step of the gusts, the direction and the twigs; returns the wind's direction now [rad]."""
        a, b = self._a_g, np.sqrt(1 - self._a_g**2)
        self.g_common = a * self.g_common + b * self.rng.standard_normal()
        self.g_tree = a * self.g_tree + b * self.rng.standard_normal(len(self.g_tree))
        self.g_dir = self._a_d * self.g_dir + np.sqrt(1 - self._a_d**2) * self.rng.standard_normal()
        u, theta = self.speed_direction()
        force = self.c * (u * np.abs(u) - self.U**2)  # [m]: the static sway of the drag beyond the mean
        w, dt = self.w[:, None], self.dt
        drive = np.stack([force, 0.1 * force], axis=1)
        acc = w * w * (drive - self.x) - 2 * TWIG_DAMPING * w * self.v
        self.v = self.v + dt * acc  # semi-implicit Euler: stable for w dt << 1 (1.5 Hz at 2 ms: 0.02)
        self.x = self.x + dt * self.v
        return theta

    def apply(self, data: mujoco.MjData, base_x: float, attached: Array) -> None:
        """One step: advance the gusts and the twigs, and move the anchors of the ``attached`` apples near the base
        (``base_x`` [m, world]) to their sway."""
        if self.cfg.still or not len(self.mocap):
            return
        theta = self._advance()
        e = np.array([np.cos(theta), np.sin(theta)])
        d = np.abs(self.rest[:, 0] - base_x)
        fade = np.clip((ACTIVE_M + FADE_M - d) / FADE_M, 0.0, 1.0)
        fade = fade * fade * (3 - 2 * fade) * attached
        sway = fade[:, None] * self.x
        pos = self.rest.copy()
        pos[:, 0] += sway[:, 0] * e[0]
        pos[:, 1] += sway[:, 0] * e[1]
        pos[:, 2] += sway[:, 1]
        data.mocap_pos[self.mocap] = pos


__all__ = ["PRESETS", "Wind", "WindConfig"]
