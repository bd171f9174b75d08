"""What a config field accepts and the checks of it: :class:`Range` (a number's interval), the one-line
:class:`ConfigError`, and the field-by-field checks :meth:`~wgps.config.schema.WorldConfig.validate` runs
(types, ranges, finiteness) with the helpers its cross-field rules word their messages with.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from dataclasses import dataclass
from typing import Annotated, Literal

from wgps.errors import WgpsError


class ConfigError(WgpsError):
    """A configuration key or value is wrong."""


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


@dataclass(frozen=True)
class Range:
    """The interval a numeric config field allows, as ``Annotated[float, Range(gt=0)]``: any subset of
    ``ge`` (>=), ``gt`` (>), ``le`` (<=) and ``lt`` (<). Every float must also be finite."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def __post_init__(self):
        if self.ge is not None and self.gt is not None or self.le is not None and self.lt is not None:
            raise TypeError("Range: give at most one lower bound (ge/gt) and one upper bound (le/lt)")

    def __contains__(self, x) -> bool:
        return (
            (self.ge is None or x >= self.ge)
            and (self.gt is None or x > self.gt)
            and (self.le is None or x <= self.le)
            and (self.lt is None or x < self.lt)
        )

    def __str__(self) -> str:
        """``>= 1``, ``> 0``, ``in [0, 40]``, ``in (0, 1]``, or empty for no bound."""
        lo = ("[", self.ge) if self.ge is not None else ("(", self.gt) if self.gt is not None else None
        hi = ("]", self.le) if self.le is not None else (")", self.lt) if self.lt is not None else None
        if lo and hi:
            return f"in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
        if lo:
            return f"{'>=' if lo[0] == '[' else '>'} {_num(lo[1])}"
        if hi:
            return f"{'<=' if hi[0] == ']' else '<'} {_num(hi[1])}"
        return ""


# -- validation --------------------------------------------------------------------------------


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x) -> bool:
    return isinstance(x, int) or math.isfinite(x)  # an int is finite however large (and too large for isfinite)


def _show(value, limit: int = 80) -> str:
    """``repr(value)`` on one line, shortened to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _seconds(x: float) -> str:
    return f"{x:.4f}" if x < 100 else f"{x:.3g}"  # a huge step in a few digits, not hundreds


def _fix(*keys: str) -> str:
    flags = " / ".join(f"--{k} VALUE" for k in keys if "." in k)  # top-level keys have no override flag
    return f"set {'it' if len(keys) == 1 else 'them'} in the config file" + (f" or with {flags}" if flags else "")


def _bad(key: str, value, rule: str) -> ConfigError:
    return ConfigError(f"config key {key!r} = {_show(value)}: {rule} ({_fix(key)})")


def _ordered(lo_key: str, lo, hi_key: str, hi) -> None:
    if lo > hi:
        lo_name, hi_name = lo_key.rsplit(".", 1)[-1], hi_key.rsplit(".", 1)[-1]
        raise ConfigError(
            f"config keys {lo_key!r} = {_show(lo)} and {hi_key!r} = {_show(hi)}: {lo_name} must be <= {hi_name} "
            f"({_fix(lo_key, hi_key)})"
        )


def _nonfinite_at(value) -> str | None:
    """Index path (``[0][2]``) of the first non-finite float in nested lists, or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return ""
    if isinstance(value, list):
        for i, v in enumerate(value):
            if (sub := _nonfinite_at(v)) is not None:
                return f"[{i}]{sub}"
    return None


def _check_fields(obj, prefix: str) -> None:
    """Every number of dataclass ``obj`` (and its sections) finite and within its :class:`Range`."""
    ranges = _ranges(type(obj))
    for name, typ in _field_types(type(obj)).items():
        key, value = prefix + name, getattr(obj, name)
        if dataclasses.is_dataclass(typ):
            _check_fields(value, key + ".")
        elif typ is int or typ is float:
            rng = ranges.get(name)
            rule = "an integer" if typ is int else "a finite number"
            rule += f" {rng}" if rng is not None and str(rng) else ""
            ok = isinstance(value, int) and not isinstance(value, bool) if typ is int else _is_number(value)
            if not (ok and _finite(value) and (rng is None or value in rng)):
                raise _bad(key, value, f"must be {rule}")
        elif typing.get_origin(typ) is list and (where := _nonfinite_at(value)) is not None:
            raise _bad(key, value, f"must hold finite numbers only (entry {where} is not)")


# -- the schema, read back -------------------------------------------------------------------


@functools.cache
def _field_types(cls) -> dict[str, typing.Any]:
    """{field: type} of dataclass ``cls``, ``Annotated[...]`` stripped to its type (cached: do not modify)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


@functools.cache
def _ranges(cls) -> dict[str, Range]:
    """{field: its :class:`Range`} of the fields of dataclass ``cls`` that declare one."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out = {}
    for f in dataclasses.fields(cls):
        if typing.get_origin(hints[f.name]) is Annotated:
            for meta in hints[f.name].__metadata__:
                if isinstance(meta, Range):
                    out[f.name] = meta
    return out


def _type_name(typ) -> str:
    origin = typing.get_origin(typ)
    if origin is Literal:
        return "{" + ",".join(map(str, typing.get_args(typ))) + "}"
    if origin is list:
        return f"list[{_type_name(typing.get_args(typ)[0])}]"
    return getattr(typ, "__name__", str(typ))
