"""``python -m wgps.evaluate``: the same as ``wgps evaluate``."""

from wgps.cli import alias

alias("evaluate")
