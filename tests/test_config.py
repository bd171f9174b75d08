from __future__ import annotations

import pytest

from wgps.config import ConfigError, WorldConfig, load_config, split_cli_overrides


def test_defaults_validate():
    cfg = load_config(WorldConfig)
    assert cfg.sim.control_hz == 40.0 and cfg.sim.horizon == 100
    assert cfg.camera.width == cfg.camera.height == 150


def test_unknown_key_names_it_and_suggests(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[sim]\nsubstep = 8\n")
    with pytest.raises(ConfigError, match=r"unknown config key sim\.'substep'.*did you mean 'substeps'"):
        load_config(WorldConfig, p)


def test_unknown_section(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[simulation]\nsubsteps = 8\n")
    with pytest.raises(ConfigError, match="simulation"):
        load_config(WorldConfig, p)


def test_wrong_type_and_bad_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[sim]\nsubsteps = "many"\n')
    with pytest.raises(ConfigError, match="sim.substeps.*expects int"):
        load_config(WorldConfig, p)
    p.write_text("[sim\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(WorldConfig, p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(WorldConfig, tmp_path / "missing.toml")


def test_cli_overrides():
    rest, ov = split_cli_overrides(["--config", "x.toml", "--sim.substeps", "8", "--scene.object=duck"])
    assert rest == ["--config", "x.toml"]
    cfg = load_config(WorldConfig, None, ov + ["scene.conditions=[[0.01, 0.0, 0.5]]"])
    assert cfg.sim.substeps == 8 and cfg.scene.object == "duck"
    assert cfg.scene.conditions == [[0.01, 0.0, 0.5]]
    with pytest.raises(ConfigError, match="must be >= 1"):
        load_config(WorldConfig, None, ["sim.substeps=0"])


def test_shipped_configs_load():
    from wgps.config import PROJECT_ROOT

    for path in sorted((PROJECT_ROOT / "configs").glob("world*.toml")):
        load_config(WorldConfig, path)
