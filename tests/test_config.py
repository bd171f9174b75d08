from __future__ import annotations

import ast
import dataclasses
import json
import re
import subprocess
import sys
import tomllib
import typing
from pathlib import Path

import pytest

from wgps.config import (
    ANY_VALUE,
    PROJECT_ROOT,
    RETIRED_KEYS,
    ConfigError,
    Range,
    WorldConfig,
    apply_overrides,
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
    with pytest.raises(ConfigError, match=r"'sim\.substeps' = 0: must be an integer >= 1"):
        load_config(WorldConfig, None, ["sim.substeps=0"])


def test_shipped_configs_load():
    from wgps.config import PROJECT_ROOT

    paths = sorted((PROJECT_ROOT / "configs").glob("*.toml"))
    assert len(paths) >= 9
    for path in paths:
        load_config(WorldConfig, path)
    pair = load_config(WorldConfig, PROJECT_ROOT / "configs/mdgps_cylinder_cube.toml")
    assert (
        pair.algorithm.objects == ["cylinder", "cube", "parts-primitives:cylinder", "parts-primitives:box"]
        and pair.algorithm.mode == "mdgps"
        and pair.algorithm.iterations == 18
        and pair.algorithm.placements == "random"
    )
    with pytest.raises(ConfigError, match="'algorithm.placements' = 'random' needs algorithm.mode = 'mdgps'"):
        load_config(WorldConfig, PROJECT_ROOT / "configs/mdgps_cylinder.toml", ["algorithm.sample_on=controllers"])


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
        "grasp.solver",
        "grasp.judgement",
        "dynamics.kind",
        "dynamics.analytic_mode",
        "cost.lqr_hessian",
        "algorithm.mode",
        "algorithm.sample_on",
        "algorithm.sample_split",
        "algorithm.placements",
        "vision.precision",
    }
    needs = {"algorithm.placements=random": ["algorithm.mode=mdgps"]}  # a rule that ties fields together
    for key, typ in literals:
        for choice in typing.get_args(typ):
            section, name = key.split(".")
            overrides = [f"{key}={choice}", *needs.get(f"{key}={choice}", [])]
            assert getattr(getattr(load_config(WorldConfig, None, overrides), section), name) == choice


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
    assert "[cost] Weights of the study's cost (the paper's cost: eef points, torques, grasp)." in lines
    assert any("mechanical_part) or a mesh/USD file path" in line for line in lines)  # a two-line docstring, joined


#: Each retired key with a value other than its old default (as a TOML value).
RETIRED_OTHER = {
    "algorithm.eval_rollouts": "3",
    "grasp.free_closing": '"camera_depth"',
    "algorithm.pose_error_share": "0.5",
    "policy.conv_lr_scale": "0.1",
    "policy.linear_skip": "true",
    "policy.vision_points": "true",
    "policy.vision_points_anchor": "0.1",
    "policy.vision_points_train_head": "true",
    "policy.feature_dropout": "0.25",
    "policy.average_iterations": "2",
    "policy.replay_iterations": "4",
}


def _retired_line(key: str) -> str:
    """The one line a config file or an override naming retired ``key`` gets."""
    r = RETIRED_KEYS[key]
    where = f"; measured in {r.measured}" if r.measured else ""
    return (
        f"config key {key!r} was removed on {r.removed}: {r.reason}{where} (delete it from the config file or "
        "the command line)"
    )


def test_retired_keys_are_dated_explained_and_no_field_again():
    assert set(RETIRED_OTHER) == set(RETIRED_KEYS)
    for key, r in RETIRED_KEYS.items():
        assert re.fullmatch(r"\d{4}-\d{2}-\d{2}", r.removed), key
        assert r.reason and "\n" not in r.reason, key
        for folder in re.findall(r"results/\S+/", r.measured or ""):
            assert (PROJECT_ROOT / folder).is_dir(), (key, folder)
    assert RETIRED_KEYS["algorithm.eval_rollouts"].measured is None  # it never did anything
    # A retired key that were a field again would be dropped from every snapshot.
    assert not RETIRED_KEYS.keys() & set(dict(_leaves(WorldConfig)))


@pytest.mark.parametrize("key", list(RETIRED_KEYS))
def test_a_retired_key_in_a_config_file_or_an_override_is_one_line(key, tmp_path, capsys):
    """A config file naming a retired key at another value than its old default, or an override naming it
    at any value, gets exactly one line naming the key, that it was removed, why and where the measurement
    is. In a file at its old default (a run's config.toml snapshot) it is ignored with one line."""
    section, name = key.split(".")
    p = tmp_path / "old.toml"
    p.write_text(f"[{section}]\n{name} = {json.dumps(_retired_default(key))}\n")
    assert load_config(WorldConfig, p) == load_config(WorldConfig)
    assert capsys.readouterr().err.strip().splitlines() == [
        f"{p}: ignored removed config keys at their old defaults: {key} (docs/removed.md)"
    ]
    if RETIRED_KEYS[key].default is not ANY_VALUE:
        p.write_text(f"[{section}]\n{name} = {RETIRED_OTHER[key]}\n")
        with pytest.raises(ConfigError) as exc:
            load_config(WorldConfig, p)
        assert str(exc.value) == _retired_line(key)
    for value in (RETIRED_OTHER[key], json.dumps(_retired_default(key))):
        with pytest.raises(ConfigError) as exc:
            load_config(WorldConfig, None, split_cli_overrides([f"--{key}", value.strip('"')])[1])
        assert str(exc.value) == _retired_line(key)
    with pytest.raises(ConfigError) as exc:
        from_dict(WorldConfig, {section: {name: 3}})
    assert str(exc.value) == _retired_line(key)


def _retired_default(key: str):
    default = RETIRED_KEYS[key].default
    return 5 if default is ANY_VALUE else default  # eval_rollouts had 5


def test_a_snapshot_with_retired_keys_at_their_defaults_loads():
    """An old run's snapshot (config.json, a policy.pt's config) holds every key of its day: the retired ones
    at their old defaults are dropped silently, and the snapshot itself is left as it is."""
    old = to_dict(WorldConfig())
    for key in RETIRED_KEYS:
        section, name = key.split(".")
        old[section][name] = _retired_default(key)
    old["algorithm"]["eval_rollouts"] = 3  # never read: any value of it loads
    old["policy"]["average_iterations"] = 1.0  # as a float: the same number
    assert from_snapshot(WorldConfig, old) == WorldConfig()
    assert old["policy"]["linear_skip"] is False and old["algorithm"]["eval_rollouts"] == 3
    old["algorithm"]["eval_rollout"] = 5  # a misspelt key is no retired one
    with pytest.raises(ConfigError, match="eval_rollout'"):
        from_snapshot(WorldConfig, old)


@pytest.mark.parametrize("key", [k for k in RETIRED_KEYS if k != "algorithm.eval_rollouts"])
def test_a_snapshot_with_a_retired_key_at_another_value_is_one_line(key):
    """A run made with a retired option did what this code cannot: one line naming where it came from, the
    key, its value, when and why it was removed and where the measurement is."""
    section, name = key.split(".")
    old = to_dict(WorldConfig())
    old[section][name] = tomllib.loads(f"v = {RETIRED_OTHER[key]}")["v"]
    with pytest.raises(ConfigError) as exc:
        from_snapshot(WorldConfig, old, "policy runs/x/policy.pt")
    r = RETIRED_KEYS[key]
    line = str(exc.value)
    assert "\n" not in line
    assert line.startswith("policy runs/x/policy.pt was trained with a removed option, which this version cannot run: ")
    value = json.dumps(old[section][name])
    assert f"{key} = {value} (removed on {r.removed}: {r.reason}; measured in {r.measured})" in line
    # True is no 1 (and 1 no True): average_iterations = true is another value
    if key == "policy.average_iterations":
        old[section][name] = True
        with pytest.raises(ConfigError, match="average_iterations = true"):
            from_snapshot(WorldConfig, old)


def test_a_snapshot_with_several_retired_options_names_them_all_in_one_line():
    old = to_dict(WorldConfig())
    old["policy"]["vision_points"] = True
    old["policy"]["feature_dropout"] = 0.25
    with pytest.raises(ConfigError) as exc:
        from_snapshot(WorldConfig, old)
    line = str(exc.value)
    assert "\n" not in line and line.startswith("the config snapshot was trained with removed options")
    assert "policy.vision_points = true (" in line and "policy.feature_dropout = 0.25 (" in line


def test_snapshot_without_a_newer_key_keeps_the_behaviour_it_was_made_with():
    """A snapshot from before vision.mask_unseen (it lacks the key) trained its vision net without the mask:
    loading it (evaluate, resume) must say false, so the key's default must stay the earlier behaviour."""
    new = to_dict(WorldConfig())
    assert from_snapshot(WorldConfig, new) == WorldConfig()
    old = {**new, "vision": {k: v for k, v in new["vision"].items() if k != "mask_unseen"}}
    assert from_snapshot(WorldConfig, old).vision.mask_unseen is False
    assert "mask_unseen" not in old["vision"]  # the snapshot itself is left as it is


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    return imported | {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}


def test_config_imports_only_errors_from_wgps():
    import wgps.config
    import wgps.cost
    import wgps.trajopt

    package = Path(wgps.config.__file__).parent
    files = sorted(package.glob("*.py"))
    assert {f.name for f in files} == {"__init__.py", "fields.py", "schema.py", "retired.py", "load.py", "reference.py"}
    for path in files:
        wgps_imports = {m for m in _imported_modules(path) if m.split(".")[0] == "wgps"}
        assert wgps_imports - {"wgps.errors"} <= {f"wgps.config.{f.stem}" for f in files}, path.name
    # The schema reads no files: no TOML parser, and nothing of the loader's.
    for name in ("fields.py", "schema.py"):
        assert _imported_modules(package / name) & {"tomllib", "tomli", "wgps.config.load"} == set(), name
    assert wgps.cost.CostConfig is wgps.config.CostConfig and wgps.trajopt.TrajOptConfig is wgps.config.TrajOptConfig


def test_importing_the_schema_loads_no_toml_parser_nor_warp_nor_torch():
    code = (
        "import sys, wgps.config.schema; "
        "print(sorted(m for m in ('tomllib', 'tomli', 'warp', 'torch', 'wgps.config.load') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=PROJECT_ROOT)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_every_exported_name_resolves():
    import wgps.config

    assert sorted(wgps.config.__all__) == sorted(set(wgps.config.__all__))
    for name in wgps.config.__all__:
        assert getattr(wgps.config, name) is not None, name
    assert wgps.config.load_config.__module__ == "wgps.config.load"
    assert set(wgps.config.__all__) <= set(dir(wgps.config))
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        wgps.config.nosuch  # noqa: B018


# -- ranges and finiteness -----------------------------------------------------------------------


def _fix(key):
    return f"(set it in the config file or with --{key} VALUE)"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("sim.control_hz=nan", "config key 'sim.control_hz' = nan: must be a finite number > 0"),
        ("sim.control_hz=-inf", "config key 'sim.control_hz' = -inf: must be a finite number > 0"),
        ("trajopt.kl_step=-1", "config key 'trajopt.kl_step' = -1.0: must be a finite number > 0"),
        ("trajopt.init_var=0", "config key 'trajopt.init_var' = 0.0: must be a finite number > 0"),
        ("sim.horizon=1", "config key 'sim.horizon' = 1: must be an integer >= 2"),
        ("gripper.pad_tilt_deg=45", "config key 'gripper.pad_tilt_deg' = 45.0: must be a finite number in [0, 40]"),
        ("cost.grasp_failure=inf", "config key 'cost.grasp_failure' = inf: must be a finite number"),
        ("sim.device=gpu", "config key 'sim.device' = 'gpu': must be 'cpu', 'cuda' or 'cuda:N'"),
        (
            "scene.conditions=[[0, 0, nan]]",
            "config key 'scene.conditions' = [[0.0, 0.0, nan]]: entry 0 = [0.0, 0.0, nan] must be three finite "
            "numbers [dx, dy, yaw]",
        ),
        (
            "scene.conditions=[[0, 0, 0], [1, 2]]",
            "config key 'scene.conditions' = [[0.0, 0.0, 0.0], [1.0, 2.0]]: entry 1 = [1.0, 2.0] must be three "
            "finite numbers [dx, dy, yaw]",
        ),
        ("scene.conditions=[]", "config key 'scene.conditions' = []: must be a list of one or more [dx, dy, yaw]"),
    ],
)
def test_bad_value_is_one_line_with_key_value_rule_and_fix(override, message):
    key = override.split("=", 1)[0]
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, None, [override])
    text = str(exc.value)
    assert text.startswith(message) and text.endswith(_fix(key)) and "\n" not in text, text


def test_top_level_key_fix_names_the_file_only():
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, None, ["seed=-1"])
    assert (
        str(exc.value)
        == "config key 'seed' = -1: must be an integer in [0, 9223372036854775807] (set it in the config file)"
    )


def test_nan_in_a_toml_file_is_rejected_at_load(tmp_path):
    p = tmp_path / "nan.toml"
    p.write_text("[sim]\ncontrol_hz = nan\n[scene]\nconditions = [[0.0, 0.0, 0.0]]\n")
    with pytest.raises(ConfigError, match=r"^config key 'sim\.control_hz' = nan: must be a finite number > 0"):
        load_config(WorldConfig, p)
    p.write_text("[scene]\nconditions = [[0.0, 0.0, inf]]\n")
    with pytest.raises(ConfigError, match=r"'scene\.conditions' = \[\[0\.0, 0\.0, inf\]\]: entry 0"):
        load_config(WorldConfig, p)


def test_cross_field_rules():
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, None, ["trajopt.min_step_mult=20"])
    assert str(exc.value) == (
        "config keys 'trajopt.min_step_mult' = 20.0 and 'trajopt.max_step_mult' = 10.0: min_step_mult must be <= "
        "max_step_mult (set them in the config file or with --trajopt.min_step_mult VALUE / "
        "--trajopt.max_step_mult VALUE)"
    )
    load_config(WorldConfig, None, ["trajopt.min_step_mult=2", "trajopt.max_step_mult=2"])  # equal is fine
    with pytest.raises(ConfigError, match=r"'trajopt\.min_eta' = 1e\+20 and 'trajopt\.max_eta' = 1e\+16"):
        load_config(WorldConfig, None, ["trajopt.min_eta=1e20"])
    with pytest.raises(
        ConfigError, match=r"'camera\.width' = 120 and 'camera\.height' = 150: .*'mdgps' needs a square"
    ):
        load_config(WorldConfig, None, ["algorithm.mode=mdgps", "camera.width=120"])
    load_config(WorldConfig, None, ["camera.width=120"])  # trajectory optimisation alone runs no network
    with pytest.raises(ConfigError, match="at least 31 px"):
        load_config(WorldConfig, None, ["algorithm.mode=mdgps", "camera.width=30", "camera.height=30"])
    load_config(WorldConfig, None, ["algorithm.mode=mdgps", "camera.width=31", "camera.height=31"])


def test_validate_checks_a_config_built_in_code():
    cfg = WorldConfig()
    cfg.trajopt.kl_step = float("nan")
    with pytest.raises(ConfigError, match=r"'trajopt\.kl_step' = nan"):
        cfg.validate()
    cfg = WorldConfig()
    cfg.sim.substeps = 2.5
    with pytest.raises(ConfigError, match=r"'sim\.substeps' = 2\.5: must be an integer >= 1"):
        cfg.validate()


def _ranges(cls, prefix=""):
    """{dotted key: Range} of every field of dataclass ``cls`` annotated with one (the annotation, read back)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            out |= _ranges(hint, f"{prefix}{f.name}.")
        elif typing.get_origin(hint) is typing.Annotated:
            (out[prefix + f.name],) = [m for m in hint.__metadata__ if isinstance(m, Range)]
    return out


def test_every_number_declares_its_range_and_defaults_are_inside():
    ranged = _ranges(WorldConfig)
    numbers = {key for key, typ in _leaves(WorldConfig) if typ in (int, float)}
    # The grasp term's two values may be any finite number (a reward is a negative cost).
    assert numbers - set(ranged) == {"cost.grasp_success", "cost.grasp_failure"}
    assert set(ranged) <= numbers
    for key, rng in ranged.items():
        assert _default(key) in rng, key


def test_range_text_and_membership():
    assert [str(Range(ge=1)), str(Range(gt=0)), str(Range(ge=0, le=40)), str(Range(gt=0, le=1)), str(Range(lt=1))] == [
        ">= 1",
        "> 0",
        "in [0, 40]",
        "in (0, 1]",
        "< 1",
    ]
    assert 0 in Range(ge=0) and 0 not in Range(gt=0) and 1 in Range(gt=0, le=1) and 1.5 not in Range(gt=0, le=1)
    with pytest.raises(TypeError):
        Range(ge=0, gt=0)


def test_config_help_shows_ranges():
    lines = config_help().splitlines()
    for line in (
        "  --sim.substeps int >= 1 (default: 16)",
        "  --sim.control_hz float > 0 (default: 40.0)",
        "  --trajopt.kl_step float > 0 (default: 0.2)",
        "  --grasp.hold_steps int >= 0 (default: 40)",
        "  --gripper.pad_tilt_deg float in [0, 40] (default: 0.0)",
        "  --cost.grasp_success float (default: -10.0)",
    ):
        assert line in lines, line
    i = lines.index("  --sim.substeps int >= 1 (default: 16)")
    assert lines[i + 1] == "      Physics substeps per control step during the episode."  # docstrings still read


# -- base files ----------------------------------------------------------------------------------


def test_base_cycle_through_parent_folder_is_reported(tmp_path):
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    (cfg / "a.toml").write_text('base = "../cfg/b.toml"\n')
    (cfg / "b.toml").write_text('base = "../cfg/a.toml"\n')
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, cfg / "a.toml")
    text = str(exc.value)
    assert text.endswith("its base configs form a cycle (a.toml -> b.toml -> a.toml)") and "\n" not in text, text
    (cfg / "c.toml").write_text('base = "./../cfg/c.toml"\n')  # a file that is its own base
    with pytest.raises(ConfigError, match=r"cycle \(c\.toml -> c\.toml\)"):
        load_config(WorldConfig, cfg / "c.toml")


def test_bad_base_names_the_file_that_refers_to_it(tmp_path):
    p = tmp_path / "top.toml"
    p.write_text("base = 3\n")
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, p)
    assert str(exc.value) == (
        f"config file {p}: base = 3 must be the path of another TOML file (a string, relative to this file)"
    )
    p.write_text('base = "missing.toml"\n')
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, p)
    assert str(exc.value) == (
        f"config file {p}: its base = 'missing.toml' is not a file (looked for {(tmp_path / 'missing.toml').resolve()})"
    )
    (tmp_path / "mid.toml").write_text('base = "sub/missing.toml"\n')
    p.write_text('base = "mid.toml"\n')
    with pytest.raises(ConfigError, match=r"mid\.toml: its base = 'sub/missing\.toml' is not a file"):
        load_config(WorldConfig, p)
    (tmp_path / "latin1.toml").write_bytes(b"seed = 1 # caf\xe9\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(WorldConfig, tmp_path / "latin1.toml")


# -- malformed overrides ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--sim.substeps"], r"^override --sim\.substeps has no value"),
        (["--sim.substeps", "--sim.horizon", "5"], r"^override --sim\.substeps has no value"),
        (["--a..b", "1"], r"key 'a\.\.b' must look like section\.key"),
        (["--.substeps", "1"], r"key '\.substeps' must look like section\.key"),
        (["--sim.", "1"], r"key 'sim\.' must look like section\.key"),
    ],
)
def test_malformed_cli_override(argv, match):
    with pytest.raises(ConfigError, match=match):
        split_cli_overrides(argv)


def test_unprintable_text_stays_on_one_line(tmp_path):
    # "\x1e" and "\u2028" end a line for str.splitlines (and for some terminals): messages escape them.
    for argv in (["--0.\x1e0"], ["--sim.substeps\u2028"]):
        with pytest.raises(ConfigError) as exc:
            split_cli_overrides(argv)
        assert len(str(exc.value).splitlines()) == 1, str(exc.value)
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, tmp_path / "a\nb.toml")
    assert len(str(exc.value).splitlines()) == 1 and "a\\nb.toml" in str(exc.value)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["sim.substeps"], r"^override 'sim\.substeps' must look like section\.key=value$"),
        (["=3"], r"^override '=3': key '' must look like section\.key"),
        (["sim..substeps=3"], r"key 'sim\.\.substeps' must look like section\.key"),
        (["sim.substeps.x=1"], r"^config key 'sim\.substeps' is a value \(int\), not a section"),
        (["sim.substeps=8", "sim.substeps.x=1"], r"'sim\.substeps' is not a section, so it has no key 'x'"),
        (["sim=3"], r"^config key 'sim' is a section, got '3'"),
        (["sim.substeps=8", "sim=3"], r"'sim' is a section; set its keys \(--sim\.KEY VALUE\)"),
        (["scene.conditions=[[0, 0, 0]", "sim.substeps=8"], r"'scene\.conditions': cannot parse"),
        (["nosuch.key=1"], r"unknown config key 'nosuch'"),
    ],
)
def test_malformed_override(overrides, match):
    with pytest.raises(ConfigError, match=match) as exc:
        load_config(WorldConfig, None, overrides)
    assert "\n" not in str(exc.value)


def test_apply_overrides_on_a_full_snapshot():
    data = apply_overrides(to_dict(WorldConfig()), ["sim.substeps=4"])
    assert data["sim"]["substeps"] == "4"
    with pytest.raises(ConfigError, match="is a section"):
        apply_overrides(to_dict(WorldConfig()), ["camera=1"])
    with pytest.raises(ConfigError, match="'seed' is not a section"):
        apply_overrides(to_dict(WorldConfig()), ["seed.x=1"])


def test_mujoco_contact_time_constant_must_span_two_substeps():
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, None, ["grasp.mujoco_timeconst=0.005", "grasp.mujoco_substeps=8"])
    assert str(exc.value).startswith(
        "config keys 'grasp.mujoco_timeconst' = 0.005 and 'grasp.mujoco_substeps' = 8: the contact time constant "
        "must be at least two substeps (0.0063 s)"
    )
    # the featherstone routine does not read it
    load_config(WorldConfig, None, ["grasp.mujoco_timeconst=0.005", "grasp.solver=featherstone"])


def test_a_control_rate_alone_is_named_by_the_rule_it_breaks():
    """``--sim.control_hz`` alone can break the MuJoCo rule (its substep is 1 / (control_hz x mujoco_substeps)):
    the message names sim.control_hz, the key the user gave, not only the grasp keys. A subnormal rate passes
    "> 0" but its control step 1 / control_hz is inf: that is named as control_hz's own problem (the fuzz test
    once drew 2.2250738585e-313 and got a message naming only the grasp keys)."""
    with pytest.raises(ConfigError) as exc:
        load_config(WorldConfig, None, ["sim.control_hz=10"])
    assert str(exc.value) == (
        "config keys 'grasp.mujoco_timeconst' = 0.01 and 'grasp.mujoco_substeps' = 8: the contact time constant "
        "must be at least two substeps (0.0250 s) of the control step of 'sim.control_hz' = 10.0 (set them in the "
        "config file or with --grasp.mujoco_timeconst VALUE / --grasp.mujoco_substeps VALUE / --sim.control_hz VALUE)"
    )
    for solver in ("mujoco", "featherstone"):
        with pytest.raises(ConfigError) as exc:
            load_config(WorldConfig, None, ["sim.control_hz=2.2250738585e-313", f"grasp.solver={solver}"])
        assert str(exc.value) == (
            "config key 'sim.control_hz' = 2.2250738585e-313: must be a number > 0 whose control step "
            "1 / control_hz is finite (set it in the config file or with --sim.control_hz VALUE)"
        )
    with pytest.raises(
        ConfigError, match=r"at least two substeps \(2\.5e\+11 s\) of the control step of 'sim\.control_hz' = 1e-12"
    ):
        load_config(WorldConfig, None, ["sim.control_hz=1e-12"])  # a huge step, in a few digits
    assert WorldConfig().sim.control_dt == 1 / 40 and "control_dt" not in to_dict(WorldConfig())["sim"]


# -- generated pages -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("page", "generate", "command"),
    [("config.md", "config_markdown", "CONFIG_MD_COMMAND"), ("removed.md", "retired_markdown", "REMOVED_MD_COMMAND")],
)
def test_generated_docs_pages_are_current(page, generate, command):
    from wgps.config import reference

    path = PROJECT_ROOT / "docs" / page
    expected = getattr(reference, generate)()
    assert path.is_file() and path.read_text() == expected, (
        f"docs/{page} is stale: regenerate it with {getattr(reference, command)}"
    )


def test_config_markdown_has_a_row_per_key_and_removed_md_a_row_per_retired_key():
    from wgps.config import config_markdown, retired_markdown

    rows = [line.split("`")[1] for line in config_markdown().splitlines() if line.startswith("| `")]
    assert rows == [key for key, _ in _leaves(WorldConfig)]  # top-level keys first, then each section's
    assert "| `sim.substeps` | int >= 1 | `16` | Physics substeps per control step during the episode. |" in (
        config_markdown().splitlines()
    )
    removed = [line.split("`")[1] for line in retired_markdown().splitlines() if line.startswith("| `")]
    assert removed == list(RETIRED_KEYS)
    assert (
        "| `policy.linear_skip` | 2026-12-24 | a linear map from the observed state to the torques beside the FC "
        "layers showed no gain | [results/vision_mask/linear_skip/](../results/vision_mask/linear_skip/) | `false` |"
    ) in retired_markdown().splitlines()
