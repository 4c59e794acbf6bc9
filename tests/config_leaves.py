"""Every leaf of the run config, walked from the dataclasses (shared by the knob and bad-input tests)."""

from __future__ import annotations

from typing import Any

from harvestvs import keys
from harvestvs.trials.closed_loop import RunConfig

Leaf = keys.Leaf


def leaves(cls: type = RunConfig, obj: Any = None, prefix: str = "") -> list[keys.Leaf]:
    return keys.leaves(cls, obj, prefix)
