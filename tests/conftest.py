"""Shared fixtures. Worlds are built once per test module: building compiles Warp kernels (cached
in ~/.cache/warp after the first run) and reads Baxter's meshes."""

from __future__ import annotations

import os

import pytest
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
os.environ.setdefault("WGPS_QUIET", "1")


def make_world(num_worlds: int = 1, *overrides: str):
    from wgps.config import WorldConfig, load_config
    from wgps.world import World

    return World(load_config(WorldConfig, None, list(overrides)), num_worlds=num_worlds)


@pytest.fixture(scope="session")
def cylinder_world():
    """One world with the default scene (cylinder); tests reset it before use."""
    return make_world(1)
