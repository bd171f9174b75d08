from __future__ import annotations

import ast
import dataclasses
import json
import typing
from pathlib import Path

import pytest

from wgps.config import (
    RETIRED_KEYS,
    ConfigError,
    WorldConfig,
    config_help,
    from_dict,
    from_snapshot,
    load_config,
    split_cli_overrides,
    to_dict,
)


def _leaves(cls, prefix=""):
    """(dotted key, type) of every non-section field of dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            yield from _leaves(typ, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name, typ


def _default(key):
    value = WorldConfig()
    for part in key.split("."):
        value = getattr(value, part)
    return value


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
    assert (
        pair.algorithm.objects == ["cylinder", "cube"]
        and pair.algorithm.mode == "mdgps"
        and pair.algorithm.iterations == 18
    )


def test_base_config_and_list_overrides(tmp_path):
    (tmp_path / "a.toml").write_text("[sim]\nsubsteps = 8\nhorizon = 50\n")
    (tmp_path / "b.toml").write_text('base = "a.toml"\n[sim]\nhorizon = 20\n')
    cfg = load_config(WorldConfig, tmp_path / "b.toml", ["algorithm.objects=cube, sphere"])
    assert (cfg.sim.substeps, cfg.sim.horizon) == (8, 20) and cfg.algorithm.objects == ["cube", "sphere"]
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_config(WorldConfig, tmp_path / "b.toml")
    with pytest.raises(ConfigError, match="sample_on"):
        load_config(WorldConfig, None, ["algorithm.sample_on=nobody"])


def test_literal_rejection_names_key_value_and_choices(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, None, split_cli_overrides(["--dynamics.kind", "fited"])[1])
    assert str(exc.value) == (
        "config key 'dynamics.kind' must be one of 'analytic', 'fitted', 'analytic+fitted', got 'fited'"
        " (did you mean 'fitted'?)"
    )
    p = tmp_path / "bad.toml"
    p.write_text("[cost]\nlqr_hessian = 3\n")
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, p)
    assert str(exc.value) == "config key 'cost.lqr_hessian' must be one of 'exact', 'gauss_newton', got 3"
    with pytest.raises(ConfigError, match=r"'sim\.solver' must be one of 'featherstone', got 'mujoco'$"):
        load_config(WorldConfig, None, ["sim.solver=mujoco"])


def test_every_literal_choice_loads():
    literals = [(key, typ) for key, typ in _leaves(WorldConfig) if typing.get_origin(typ) is typing.Literal]
    assert {key for key, _ in literals} == {
        "sim.solver",
        "dynamics.kind",
        "dynamics.analytic_mode",
        "cost.lqr_hessian",
        "algorithm.mode",
        "algorithm.sample_on",
    }
    for key, typ in literals:
        for choice in typing.get_args(typ):
            section, name = key.split(".")
            assert getattr(getattr(load_config(WorldConfig, None, [f"{key}={choice}"]), section), name) == choice


def test_config_help_covers_every_field():
    lines = config_help().splitlines()
    key_lines = {line.split()[0]: i for i, line in enumerate(lines) if line.startswith("  --")}
    leaves = dict(_leaves(WorldConfig))
    assert set(key_lines) == {f"--{key}" for key in leaves}
    for key in leaves:
        i = key_lines[f"--{key}"]
        assert f"(default: {json.dumps(_default(key))})" in lines[i], lines[i]
        doc = lines[i + 1]
        assert doc.startswith("      ") and doc.strip() and not doc.strip().startswith("--"), (key, doc)
    for f in dataclasses.fields(WorldConfig):
        if dataclasses.is_dataclass(typing.get_type_hints(WorldConfig)[f.name]):
            assert any(line.startswith(f"[{f.name}] ") and len(line) > len(f.name) + 3 for line in lines), f.name
    assert '  --dynamics.kind {analytic,fitted,analytic+fitted} (default: "analytic")' in lines
    assert "  --scene.conditions list[list[float]] (default: [[0.0, 0.0, 0.0]])" in lines
    assert "[cost] Weights of the study's cost (PAPER.md, section Cost)." in lines
    assert any("mechanical_part) or a mesh/USD file path" in line for line in lines)  # a two-line docstring, joined


def test_snapshot_drops_retired_keys_but_config_files_reject_them(tmp_path):
    old = to_dict(WorldConfig())
    old["algorithm"]["eval_rollouts"] = 5
    assert from_snapshot(WorldConfig, old) == WorldConfig()
    assert old["algorithm"]["eval_rollouts"] == 5
    old["algorithm"]["eval_rollout"] = 5
    with pytest.raises(ConfigError, match="eval_rollout'"):
        from_snapshot(WorldConfig, old)
    retired = r"unknown config key algorithm\.'eval_rollouts' \(retired"
    with pytest.raises(ConfigError, match=retired):
        load_config(WorldConfig, None, split_cli_overrides(["--algorithm.eval_rollouts", "3"])[1])
    p = tmp_path / "old.toml"
    p.write_text("[algorithm]\neval_rollouts = 3\n")
    with pytest.raises(ConfigError, match=retired):
        load_config(WorldConfig, p)
    with pytest.raises(ConfigError, match=retired):
        from_dict(WorldConfig, {"algorithm": {"eval_rollouts": 3}})
    # A retired key that were a field again would be dropped from every snapshot.
    assert not RETIRED_KEYS & set(dict(_leaves(WorldConfig)))


def test_config_imports_only_errors_from_wgps():
    import wgps.config
    import wgps.cost
    import wgps.trajopt

    tree = ast.parse(Path(wgps.config.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert {m for m in imported if m.split(".")[0] == "wgps"} == {"wgps.errors"}
    assert wgps.cost.CostConfig is wgps.config.CostConfig and wgps.trajopt.TrajOptConfig is wgps.config.TrajOptConfig
