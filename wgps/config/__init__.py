"""Typed configuration: one dataclass per concern, loaded from TOML, overridable from the command line.

- :mod:`wgps.config.schema`: the dataclasses (:class:`WorldConfig` and its sections), each field's type,
  :class:`Range`, default and docstring, and :meth:`WorldConfig.validate`; no file I/O, no TOML parser.
- :mod:`wgps.config.retired`: :data:`RETIRED_KEYS`, the keys that were removed, and why.
- :mod:`wgps.config.load`: TOML files (``base =``), ``--section.key VALUE`` overrides, coercion, saved
  snapshots (:func:`load_config`, :func:`from_snapshot`, ...). Imported on first use of one of its names,
  so that importing the schema loads no TOML parser.
- :mod:`wgps.config.reference`: :func:`config_help` (``wgps config``), :func:`config_markdown`
  (``docs/config.md``) and :func:`retired_markdown` (``docs/removed.md``).

Unknown keys, wrongly typed values, values outside a field's ``Literal`` choices and numbers that are not
finite or outside a field's :class:`Range` raise :class:`ConfigError`, one line naming the key, the value,
the rule and the fix. Import every name from here (``from wgps.config import WorldConfig, load_config``).
"""

from __future__ import annotations

import importlib
import typing

from wgps.config.fields import ConfigError, Range
from wgps.config.reference import config_help, config_markdown, retired_markdown
from wgps.config.retired import ANY_VALUE, RETIRED_KEYS, Retired
from wgps.config.schema import (
    MIN_POLICY_IMAGE,
    PROJECT_ROOT,
    AlgorithmConfig,
    CameraConfig,
    CostConfig,
    DynamicsConfig,
    GraspConfig,
    GripperConfig,
    PolicyConfig,
    RefineConfig,
    SceneConfig,
    SimConfig,
    TrajOptConfig,
    VisionConfig,
    WorldConfig,
)

if typing.TYPE_CHECKING:
    from wgps.config.load import (
        apply_overrides,
        from_dict,
        from_snapshot,
        load_config,
        load_toml,
        resolve_path,
        split_cli_overrides,
        to_dict,
        with_object,
    )

#: Names of :mod:`wgps.config.load`, imported on first use (it imports the TOML parser).
_LOADER = (
    "apply_overrides",
    "from_dict",
    "from_snapshot",
    "load_config",
    "load_toml",
    "resolve_path",
    "split_cli_overrides",
    "to_dict",
    "with_object",
)

__all__ = [
    # schema
    "MIN_POLICY_IMAGE",
    "PROJECT_ROOT",
    "AlgorithmConfig",
    "CameraConfig",
    "ConfigError",
    "CostConfig",
    "DynamicsConfig",
    "GraspConfig",
    "GripperConfig",
    "PolicyConfig",
    "RefineConfig",
    "Range",
    "SceneConfig",
    "SimConfig",
    "TrajOptConfig",
    "VisionConfig",
    "WorldConfig",
    # retired keys
    "ANY_VALUE",
    "RETIRED_KEYS",
    "Retired",
    # loading
    "apply_overrides",
    "from_dict",
    "from_snapshot",
    "load_config",
    "load_toml",
    "resolve_path",
    "split_cli_overrides",
    "to_dict",
    "with_object",
    # reference
    "config_help",
    "config_markdown",
    "retired_markdown",
]


def __getattr__(name: str):
    if name in _LOADER:
        value = getattr(importlib.import_module("wgps.config.load"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'wgps.config' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
