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

    paths = sorted((PROJECT_ROOT / "configs").glob("*.toml"))
    assert len(paths) >= 9
    for path in paths:
        load_config(WorldConfig, path)
    pair = load_config(WorldConfig, PROJECT_ROOT / "configs/mdgps_cylinder_cube.toml")
    assert pair.algorithm.objects == ["cylinder", "cube"] and pair.algorithm.mode == "mdgps" and pair.algorithm.iterations == 18


def test_base_config_and_list_overrides(tmp_path):
    (tmp_path / "a.toml").write_text('[sim]\nsubsteps = 8\nhorizon = 50\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n[sim]\nhorizon = 20\n')
    cfg = load_config(WorldConfig, tmp_path / "b.toml", ["algorithm.objects=cube, sphere"])
    assert (cfg.sim.substeps, cfg.sim.horizon) == (8, 20) and cfg.algorithm.objects == ["cube", "sphere"]
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_config(WorldConfig, tmp_path / "b.toml")
    with pytest.raises(ConfigError, match="sample_on"):
        load_config(WorldConfig, None, ["algorithm.sample_on=nobody"])
