"""Loading a config: TOML files (with ``base =``), command-line overrides, coercion to the schema's types,
saved snapshots, and the removed keys.

A TOML file has one table per concern (``[scene]``, ``[sim]``, ``[dynamics]``, ...) plus top-level scalars
(``seed``); a top-level ``base = "other.toml"`` loads that file first. On the command line,
``--sim.substeps 32`` overrides one field. Unknown keys, wrongly typed values and values outside a field's
``Literal`` choices raise :class:`~wgps.config.schema.ConfigError` here; :meth:`WorldConfig.validate` then
checks ranges and the rules between fields. A key in :data:`~wgps.config.retired.RETIRED_KEYS` is rejected
with when and why it was removed; :func:`from_snapshot` reads the configs older versions saved with their runs.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import sys
import tomllib
import typing
from pathlib import Path
from typing import Literal

from wgps.config.fields import ConfigError, _field_types, _show, _type_name
from wgps.config.retired import ANY_VALUE, RETIRED_KEYS
from wgps.config.schema import PROJECT_ROOT

T = typing.TypeVar("T")


def _printable(text) -> str:
    """``text`` as it is if it prints on one line, else as ``repr`` (escaped)."""
    text = str(text)
    return text if text.isprintable() else repr(text)


def _retired_why(key: str) -> str:
    r = RETIRED_KEYS[key]
    where = f"; measured in {r.measured}" if r.measured else ""
    return f"removed on {r.removed}: {r.reason}{where}"


def _unknown(key: str, where: str, known: list[str]) -> ConfigError:
    if where + key in RETIRED_KEYS:
        return ConfigError(
            f"config key {where + key!r} was {_retired_why(where + key)} (delete it from the config file or the "
            "command line)"
        )
    if close := difflib.get_close_matches(key, known, n=1):
        hint = f" (did you mean {close[0]!r}?)"
    else:
        hint = f" (known: {', '.join(known)})"
    return ConfigError(f"unknown config key {where}{key!r}{hint}")


def _coerce(value, typ, key: str):
    origin = typing.get_origin(typ)
    if origin is Literal:
        allowed = typing.get_args(typ)
        # The type test keeps True from passing for 1 (and 1 for 1.0).
        if any(type(value) is type(a) and value == a for a in allowed):
            return value
        choices = [a for a in allowed if isinstance(a, str)]
        close = difflib.get_close_matches(value, choices, n=1) if isinstance(value, str) else []
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"config key {key!r} must be one of {', '.join(map(repr, allowed))}, got {value!r}{hint}")
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
    elif typ is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
    elif typ is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:  # an int beyond float's range
                raise ConfigError(f"config key {key!r} = {_show(value)}: too large for a float") from None
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
    elif typ is str:
        if isinstance(value, str):
            return value
    elif origin is list:
        if isinstance(value, str) and typing.get_args(typ) == (str,) and not value.lstrip().startswith("["):
            value = [v.strip() for v in value.split(",") if v.strip()]  # --algorithm.objects cylinder,cube
        if isinstance(value, str):
            try:
                value = tomllib.loads(f"v = {value}")["v"]
            except (tomllib.TOMLDecodeError, RecursionError):
                raise ConfigError(f"config key {key!r}: cannot parse {_show(value)} as a list") from None
        if isinstance(value, list):
            (inner,) = typing.get_args(typ)
            return [_coerce(v, inner, key) for v in value]
    raise ConfigError(f"config key {key!r} expects {_type_name(typ)}, got {_show(value)}")


def from_dict(cls: type[T], data: dict, where: str = "") -> T:
    """Build dataclass ``cls`` from a nested dict, rejecting unknown keys and wrong types."""
    types = _field_types(cls)
    if not isinstance(data, dict):
        raise ConfigError(f"config {where.rstrip('.') or 'data'!r} must be a table, got {_show(data)}")
    kwargs = {}
    for key, value in data.items():
        if not isinstance(key, str):
            raise ConfigError(f"config key {where}{key!r} is not a name")
        if key not in types:
            raise _unknown(key, where, list(types))
        typ = types[key]
        if dataclasses.is_dataclass(typ):
            if not isinstance(value, dict):
                raise ConfigError(
                    f"config key {where}{key!r} is a section, got {_show(value)}: set its keys instead "
                    f"([{where}{key}] in the config file, or --{where}{key}.KEY VALUE)"
                )
            kwargs[key] = from_dict(typ, value, f"{where}{key}.")
        elif isinstance(value, dict):
            raise ConfigError(
                f"config key {where + key!r} is a value ({_type_name(typ)}), not a section: got {_show(value)}"
            )
        else:
            kwargs[key] = _coerce(value, typ, where + key)
    return cls(**kwargs)


def _at_retired_default(key: str, value) -> bool:
    default = RETIRED_KEYS[key].default
    # The type test keeps True from passing for 1 (average_iterations) and 0 for False.
    return default is ANY_VALUE or (isinstance(value, bool) == isinstance(default, bool) and value == default)


def _without_retired(data: dict, dropped: list[str], kept: list[tuple[str, object]], where: str = "") -> dict:
    """``data`` without its :data:`RETIRED_KEYS`: those at their old default are added to ``dropped``, the
    others to ``kept`` as ``(key, value)``."""
    out = {}
    for k, v in data.items():
        key = f"{where}{k}"
        if key in RETIRED_KEYS:
            if _at_retired_default(key, v):
                dropped.append(key)
            else:
                kept.append((key, v))
        elif isinstance(v, dict):
            out[k] = _without_retired(v, dropped, kept, key + ".")
        else:
            out[k] = v
    return out


def from_snapshot(cls: type[T], data: dict, source: str = "the config snapshot") -> T:
    """Build ``cls`` from a saved config snapshot (:func:`to_dict` of an older version): as :func:`from_dict`,
    but the :data:`RETIRED_KEYS` it holds at their old defaults are dropped. One at another value raises
    :class:`ConfigError`, one line naming ``source``, the key, its value and where its measurement lives: that
    run did what this code no longer does. ``data`` is left as it is."""
    kept: list[tuple[str, object]] = []
    data = _without_retired(data, [], kept) if isinstance(data, dict) else data
    if kept:
        options = "a removed option" if len(kept) == 1 else "removed options"
        named = "; ".join(f"{key} = {json.dumps(v, default=str)} ({_retired_why(key)})" for key, v in kept)
        raise ConfigError(
            f"{source} was trained with {options}, which this version cannot run: {named} (use the "
            "code version that trained it)"
        )
    return from_dict(cls, data)


def with_object(cfg, name: str):
    """``cfg`` (a WorldConfig) with ``scene.object = name``: the config of one object's World."""
    return dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, object=name))


def to_dict(cfg) -> dict:
    """The config as plain nested dicts (for snapshots)."""
    return dataclasses.asdict(cfg)


def resolve_path(path: str | Path) -> Path:
    """A path as given (absolute, or relative to the working directory), else relative to the project root."""
    p = Path(path)
    try:
        p = p.expanduser()
    except RuntimeError:  # "~user/..." of no known user: left as written (and then not found)
        pass
    if p.is_absolute() or p.exists():
        return p
    return PROJECT_ROOT / p


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_toml(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """A TOML config; a top-level ``base = "other.toml"`` (relative to this file) is loaded first and overridden."""
    p = resolve_path(path)
    path = _printable(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(p, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {' '.join(str(exc).split())}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {path} is not valid TOML: it is not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc.strerror or exc}") from None
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(
            f"config file {path}: base = {_show(base)} must be the path of another TOML file (a string, "
            "relative to this file)"
        )
    try:
        here = p.resolve()
        target = (p.parent / Path(base).expanduser()).resolve()  # normalised: "../cfg/x.toml" cycles are found
    except RuntimeError as exc:  # "~user" of no known user, a symlink loop
        raise ConfigError(f"config file {path}: base = {_show(base)} cannot be resolved ({exc})") from None
    chain = (*_seen, here)
    if target in chain:
        names = " -> ".join(c.name for c in (*chain[chain.index(target) :], target))
        raise ConfigError(f"config file {path}: its base configs form a cycle ({_printable(names)})")
    if not target.is_file():
        raise ConfigError(f"config file {path}: its base = {base!r} is not a file (looked for {_printable(target)})")
    return _merge(load_toml(target, chain), data)


def _override_parts(item: str, dotted: str) -> list[str]:
    """The key path of an override ``section.key``, checked: names, none empty."""
    parts = dotted.lstrip("-").split(".")
    if not all(part.strip() for part in parts):
        raise ConfigError(f"override {_show(item)}: key {dotted!r} must look like section.key (no empty names)")
    return parts


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``section.key=value`` (or ``section.key value`` pairs already joined) to a nested dict."""
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ConfigError(f"override {_show(item)} must look like section.key=value")
        dotted, value = item.split("=", 1)
        parts = _override_parts(item, dotted)
        node = data
        for i, part in enumerate(parts[:-1]):
            if part not in node:
                node[part] = {}
            node = node[part]
            if not isinstance(node, dict):
                where = ".".join(parts[: i + 1])
                raise ConfigError(
                    f"override {_show(item)}: {where!r} is not a section, so it has no key {parts[i + 1]!r}"
                )
        if isinstance(node.get(parts[-1]), dict):
            key = ".".join(parts)
            raise ConfigError(f"override {_show(item)}: {key!r} is a section; set its keys (--{key}.KEY VALUE)")
        node[parts[-1]] = value
    return data


def split_cli_overrides(argv: list[str]) -> tuple[list[str], list[str]]:
    """Separate ``--section.key value`` / ``--section.key=value`` overrides from the other arguments."""
    rest, overrides = [], []
    i = 0
    while i < len(argv):
        arg = argv[i]
        dotted = arg.split("=", 1)[0]
        if arg.startswith("--") and "." in dotted:
            _override_parts(arg, dotted[2:])
            if "=" in arg:
                overrides.append(arg[2:])
            elif i + 1 < len(argv) and not argv[i + 1].startswith("--"):
                overrides.append(f"{arg[2:]}={argv[i + 1]}")
                i += 1
            else:
                arg = _printable(arg)
                raise ConfigError(f"override {arg} has no value (give {arg} VALUE or {arg}=VALUE)")
        else:
            rest.append(arg)
        i += 1
    return rest, overrides


def _toml_without_retired(path: str | Path) -> dict:
    """:func:`load_toml` of ``path`` without the :data:`RETIRED_KEYS` it holds at their old defaults (a run's
    ``config.toml`` snapshot names every key of its day), with one line on stderr naming them; one at
    another value is refused in one line, as :func:`from_dict` refuses it."""
    dropped: list[str] = []
    kept: list[tuple[str, object]] = []
    data = _without_retired(load_toml(path), dropped, kept)
    if kept:
        raise _unknown(kept[0][0], "", [])
    if dropped:
        print(
            f"{_printable(str(path))}: ignored removed config keys at their old defaults: {', '.join(dropped)} "
            "(docs/removed.md)",
            file=sys.stderr,
        )
    return data


def load_config(cls: type[T], path: str | Path | None = None, overrides: list[str] | None = None) -> T:
    """Load ``cls`` from a TOML file (or defaults) with command-line overrides, validated. A removed key in
    the file at its old default is ignored with one line; at another value, or on the command line, it is
    an error naming where its measurement is."""
    data = _toml_without_retired(path) if path else {}
    data = apply_overrides(data, overrides or [])
    cfg = from_dict(cls, data)
    validate = getattr(cfg, "validate", None)
    return validate() if validate else cfg
