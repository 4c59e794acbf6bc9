"""Every leaf of the run config, walked from the dataclasses (shared by the knob and bad-input tests)."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, get_args, get_origin, get_type_hints

from harvestvs.experiments.closed_loop import RunConfig
from harvestvs.validation import Bounds


@dataclasses.dataclass(frozen=True)
class Leaf:
    key: str
    """Dotted key (``gains.kinematic.box``)."""
    type: Any
    default: Any
    bounds: Bounds | None


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
        # float | tuple[float, ...] (K1): keep the scalar form
        return args[0], type(None) in get_args(tp)
    return tp, False


def leaves(cls: type = RunConfig, obj: Any = None, prefix: str = "") -> list[Leaf]:
    obj = obj if obj is not None else cls()
    hints = get_type_hints(cls)
    out: list[Leaf] = []
    for f in dataclasses.fields(cls):
        tp, _ = _unwrap_optional(hints[f.name])
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            out += leaves(tp, value, f"{prefix}{f.name}.")
        else:
            b = f.metadata.get("bounds")
            out.append(Leaf(prefix + f.name, tp, value, b if isinstance(b, Bounds) else None))
    return out
