"""Every configuration key, walked from the frozen dataclasses: its default, range, unit and one-line meaning.

The meaning and the unit come from the attribute docstring under each field (``rate_hz: float = bounded(...)`` then
``\"\"\"Frame rate [Hz] ...\"\"\"``): the first sentence, and the first ``[...]`` in it. ``harvestvs config`` prints the
table and ``--dump`` a complete TOML; the tests walk the same leaves to check that each one reaches what it
configures.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import itertools
import re
import textwrap
import types
import typing
from typing import Any, get_args, get_origin, get_type_hints

from harvestvs.validation import Bounds


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One configuration key (a leaf of the nested dataclasses)."""

    key: str
    """Dotted key (``gains.kinematic.box``)."""
    type: Any
    default: Any
    bounds: Bounds | None
    doc: str = ""
    """The field's attribute docstring (empty where it has none)."""

    @property
    def meaning(self) -> str:
        """The docstring's first sentence (outside parentheses), on one line, without reST markup."""
        text = re.sub(r":\w+:`~?([^`]+)`", r"\1", " ".join(self.doc.split())).replace("``", "")
        depth = 0
        for i, ch in enumerate(text):
            depth += (ch in "([") - (ch in ")]")
            if ch == "." and depth == 0 and (i + 1 == len(text) or text[i + 1] == " "):
                return text[:i]
        return text.rstrip(".")

    @property
    def unit(self) -> str:
        """The first ``[...]`` of the docstring's first sentence (``Hz``, ``px``, ``mm per m^2``), else empty."""
        m = re.search(r"\[([^\]]+)\]", self.meaning)
        return m.group(1) if m else ""

    @property
    def allowed(self) -> str:
        """What values it takes: the declared range, the choices of a ``Literal``, or the type."""
        if get_origin(self.type) is typing.Literal:
            return " | ".join(str(a) for a in get_args(self.type))
        if self.type is bool:
            return "true | false"
        if self.type is str:
            return "text"
        if self.bounds is not None:
            return self.bounds.describe()
        return getattr(self.type, "__name__", str(self.type))


def _unwrap_optional(tp: Any) -> Any:
    """``X | None`` -> ``X``; ``float | tuple[float, ...]`` -> ``float`` (the scalar form)."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return args[0]
    return tp


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of dataclass ``cls`` (and its bases), by field name."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def leaves(cls: type, obj: Any = None, prefix: str = "") -> list[Leaf]:
    """Every leaf of dataclass ``cls`` with the values of ``obj`` (default: ``cls()``), depth first."""
    obj = obj if obj is not None else cls()
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    out: list[Leaf] = []
    for f in dataclasses.fields(cls):
        tp = _unwrap_optional(hints[f.name])
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            out += leaves(tp, value, f"{prefix}{f.name}.")
        else:
            b = f.metadata.get("bounds")
            out.append(Leaf(prefix + f.name, tp, value, b if isinstance(b, Bounds) else None, docs.get(f.name, "")))
    return out


def _shown(v: Any) -> str:
    from harvestvs.config import toml_value

    if v is None:
        return "(from the preset / derived)"
    text = toml_value(list(v) if isinstance(v, tuple) else v)
    return text if len(text) <= 40 else text[:37] + "..."


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3].rstrip() + "..."


def table(items: list[Leaf]) -> str:
    """A plain-text table: key, default, allowed values, unit, meaning."""
    rows = [(leaf.key, _shown(leaf.default), leaf.allowed, leaf.unit, _clip(leaf.meaning, 110)) for leaf in items]
    head = ("key", "default", "allowed", "unit", "meaning")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4] for r in [head, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 7)
    return "\n".join(line.rstrip() for line in lines) + "\n"


def commented_toml(obj: Any) -> str:
    """``obj`` (a config dataclass) as a complete TOML, each key with its meaning as a comment; keys without a value
    (taken from a preset) are shown commented out."""
    from harvestvs.config import toml_value

    by_table: dict[str, list[Leaf]] = {}
    for leaf in leaves(type(obj), obj):
        table_name, _, _ = leaf.key.rpartition(".")
        by_table.setdefault(table_name, []).append(leaf)
    lines: list[str] = []
    for name, items in by_table.items():
        if name:
            lines.append(f"\n[{name}]")
        for leaf in items:
            short = leaf.key.rpartition(".")[2]
            note = f"  # {_clip(leaf.meaning, 100)}" if leaf.meaning else ""
            if leaf.default is None:
                lines.append(f"# {short} = ...{note}")
            else:
                v = list(leaf.default) if isinstance(leaf.default, tuple) else leaf.default
                lines.append(f"{short} = {toml_value(v)}{note}")
    return "\n".join(lines).lstrip("\n") + "\n"
