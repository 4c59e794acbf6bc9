"""Declared ranges for config fields: one place per knob, next to its docstring.

A field declares its physical range where it is defined::

    rate_hz: float = bounded(30.0, gt=0, le=1000)
    \"\"\"Frame rate [Hz].\"\"\"

and the dataclass calls :func:`check_fields` in ``__post_init__``. Every number is checked to be
finite (unless ``allow_inf``) and inside the range; tuples are checked entry by entry. A violation
raises :class:`FieldError`, which knows the field name, so the config loader can name the dotted
key and the file (``configs/x.toml: 'sensor.rate_hz' must be in (0, 1000], got inf``).

No MuJoCo here: the controller side uses it too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


class FieldError(ValueError):
    """A field value outside its declared range: ``key`` names the field, ``reason`` says why."""

    def __init__(self, owner: str, key: str, reason: str) -> None:
        self.owner = owner
        self.key = key
        self.reason = reason
        super().__init__(f"{owner}.{key} {reason}")


@dataclass(frozen=True)
class Bounds:
    """An interval with open or closed ends; ``None`` ends are unbounded."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    allow_inf: bool = False
    integer: bool = False

    def describe(self) -> str:
        lo = "(" if self.gt is not None else "["
        hi = ")" if self.lt is not None else "]"
        a = self.gt if self.gt is not None else self.ge
        b = self.lt if self.lt is not None else self.le
        if a is None and b is None:
            return "finite"
        text = f"in {lo}{_num(a, '-inf')}, {_num(b, 'inf')}{hi}"
        return text + " or inf" if self.allow_inf and b is not None else text

    def check(self, x: Any, shown: str | None = None) -> str | None:
        """``None`` if ``x`` is acceptable, else the reason (``must be in (0, 10], got nan``); ``shown`` is
        how the value is quoted (default ``repr(x)``)."""
        got = repr(x) if shown is None else shown
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            return f"must be a number, got {got}"
        if self.integer and not isinstance(x, int):
            return f"must be an integer, got {got}"
        xf = float(x)
        if math.isnan(xf) or (math.isinf(xf) and not (self.allow_inf and xf > 0)):
            return f"must be finite and {self.describe()}, got {got}"
        if math.isinf(xf):
            return None  # +inf where allowed: "no limit"
        ok = (
            (self.ge is None or xf >= self.ge)
            and (self.gt is None or xf > self.gt)
            and (self.le is None or xf <= self.le)
            and (self.lt is None or xf < self.lt)
        )
        return None if ok else f"must be {self.describe()}, got {got}"


def _num(v: float | None, default: str) -> str:
    if v is None:
        return default
    if float(v).is_integer() and abs(v) < 1e16:
        return str(int(v))
    return f"{v:g}"


def bounded(
    default: Any = dataclasses.MISSING,
    *,
    default_factory: Any = dataclasses.MISSING,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    allow_inf: bool = False,
    integer: bool | None = None,
) -> Any:
    """A dataclass field with a declared range (checked by :func:`check_fields`).

    ``integer`` defaults to whether the default (or a tuple default's first entry) is an ``int``.
    """
    if integer is None:
        probe = default[0] if isinstance(default, tuple) and default else default
        integer = isinstance(probe, int) and not isinstance(probe, bool)
    meta = {"bounds": Bounds(ge=ge, gt=gt, le=le, lt=lt, allow_inf=allow_inf, integer=integer)}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def check_fields(obj: Any) -> None:
    """Check every field of dataclass instance ``obj`` that declares :class:`Bounds`; ``None`` passes."""
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        b = f.metadata.get("bounds")
        if b is None:
            continue
        value = getattr(obj, f.name)
        if value is None:
            continue
        if isinstance(value, (tuple, list)):
            for i, x in enumerate(value):
                reason = b.check(x)
                if reason:
                    raise FieldError(owner, f"{f.name}[{i}]", reason)
        else:
            reason = b.check(value)
            if reason:
                raise FieldError(owner, f.name, reason)
