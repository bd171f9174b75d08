"""Fuzzing the config loader: whatever a dict, an override or a config file holds, the result is either a valid
config (every number finite and within its field's declared range) or one :class:`WgpsError` line naming a key;
never another exception. The command-line runs check that such errors end ``wgps train`` before it builds anything.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import resource
import subprocess
import sys
import time
import typing

import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from wgps.config import PROJECT_ROOT, Range, WorldConfig, from_dict, load_config, split_cli_overrides
from wgps.errors import WgpsError

#: No example database: it would be written into the repository (``.hypothesis/``). Under ``CI`` the
#: ``ci`` profile of conftest.py also derandomises the draws; these settings keep that (unset fields inherit).
FUZZ = settings(max_examples=300, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


def _schema(cls, prefix=""):
    """(dotted key, type, Range or None) of every leaf field of dataclass ``cls``, read from the annotations."""
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            yield from _schema(hint, f"{prefix}{f.name}.")
            continue
        rng = None
        if typing.get_origin(hint) is typing.Annotated:
            hint, *meta = typing.get_args(hint)
            rng = next(m for m in meta if isinstance(m, Range))
        yield prefix + f.name, hint, rng


LEAVES = {key: (typ, rng) for key, typ, rng in _schema(WorldConfig)}
SECTIONS = sorted({key.split(".")[0] for key in LEAVES if "." in key})
TOP_LEVEL = sorted(key for key in LEAVES if "." not in key)
FLOAT_KEYS = sorted(key for key, (typ, _) in LEAVES.items() if typ is float)

FINITE = st.floats(allow_nan=False, allow_infinity=False)
#: Values wrong for most fields: not finite, negative, zero, huge, of another type.
BAD = st.one_of(
    st.sampled_from([math.nan, -math.nan, math.inf, -math.inf]),
    st.sampled_from([-1, -1.0, 0, 0.0, -0.0, 1e308, -1e308, 10**30, 10**400, -(10**400), 2**63, True, False, None]),
    st.sampled_from(
        ["", "nan", "inf", "-1", "1e999", "abc", "[", [], [math.nan], [[0.0, 0.0, math.nan]], [[1.0, 2.0]]]
    ),
    st.sampled_from([[[0, 0, 0]], [["a", 0, 0]], [[0, 0, math.inf]], {}, {"x": 1}, {"substeps": 2}]),
    st.floats(),
    st.integers(),
    st.text(max_size=12),
    st.lists(st.floats(), max_size=4),
    st.lists(st.lists(st.floats(), max_size=4), max_size=3),
)


def _valid(key, typ, rng):
    """A value within the field's type and range."""
    if typ is bool:
        return st.booleans()
    if typing.get_origin(typ) is typing.Literal:
        return st.sampled_from(typing.get_args(typ))
    if typ is int and rng is None:
        return st.integers()
    if typ is int:
        lo = rng.ge if rng.ge is not None else rng.gt + 1
        hi = rng.le if rng.le is not None else rng.lt - 1 if rng.lt is not None else None
        return st.integers(min_value=lo, max_value=hi if hi is not None else lo + 10**6)
    if typ is float:
        if rng is None:
            return FINITE
        lo, hi = (rng.ge if rng.ge is not None else rng.gt), (rng.le if rng.le is not None else rng.lt)
        return st.floats(
            min_value=lo,
            max_value=hi,
            exclude_min=rng.gt is not None,
            exclude_max=rng.lt is not None,
            allow_nan=False,
            allow_infinity=False,
        )
    if key == "sim.device":
        return st.sampled_from(["cpu", "cuda", "cuda:1"])
    if typ is str:
        return st.text(max_size=12)
    if typ == list[str]:
        return st.lists(st.text(max_size=8), max_size=3)
    if typ == list[list[float]]:
        return st.lists(st.lists(FINITE, min_size=3, max_size=3), min_size=1, max_size=3)
    raise AssertionError(f"no strategy for {key}: {typ}")


def _leaf(key):
    typ, rng = LEAVES[key]
    return st.one_of(_valid(key, typ, rng), _valid(key, typ, rng), BAD)  # valid two times in three


def _section(name):
    fields = {key.split(".", 1)[1]: _leaf(key) for key in LEAVES if key.startswith(name + ".")}
    return st.fixed_dictionaries({}, optional=fields)


GARBAGE_KEYS = st.dictionaries(st.text(max_size=8), BAD, max_size=1)
#: Any keys, each valid or not, sections or not, and now and then a key that is no field.
MIXED = st.tuples(
    st.fixed_dictionaries(
        {},
        optional={
            **{name: st.one_of(_section(name), _section(name), _section(name), BAD) for name in SECTIONS},
            **{key: _leaf(key) for key in TOP_LEVEL},
        },
    ),
    st.one_of(st.just({}), st.just({}), st.just({}), GARBAGE_KEYS),
).map(lambda parts: {**parts[0], **parts[1]})


def _set(data: dict, key: str, value) -> dict:
    *sections, name = key.split(".")
    node = data
    for section in sections:
        node = node.setdefault(section, {})
    node[name] = value
    return data


def _consistent(data: dict) -> dict:
    """Valid fields made to meet the rules between fields, too."""
    t, cam = data["trajopt"], data["camera"]
    t["min_step_mult"], t["max_step_mult"] = sorted((t["min_step_mult"], t["max_step_mult"]))
    t["min_eta"], t["max_eta"] = sorted((t["min_eta"], t["max_eta"]))
    if data["algorithm"]["mode"] == "mdgps":
        cam["width"] = cam["height"] = max(31, cam["height"])
    return data


def _nest(flat: dict) -> dict:
    return {key: value for key, value in flat.items() if "." not in key} | {
        name: {k.split(".", 1)[1]: v for k, v in flat.items() if k.startswith(name + ".")} for name in SECTIONS
    }


#: Every field given a value of its type within its range; the rules between fields met, or left to chance.
VALID = st.tuples(st.fixed_dictionaries({key: _valid(key, *LEAVES[key]) for key in LEAVES}), st.booleans()).map(
    lambda t: _consistent(_nest(t[0])) if t[1] else _nest(t[0])
)
CONSISTENT = st.fixed_dictionaries({key: _valid(key, *LEAVES[key]) for key in LEAVES}).map(
    lambda flat: _consistent(_nest(flat))
)
NONFINITE = st.sampled_from([math.nan, math.inf, -math.inf, "nan", "inf", "-inf"])


def _edges(key):
    """Values on and just past the bounds of the field's range, and other numbers a range must judge."""
    typ, rng = LEAVES[key]
    bounds = [b for b in (rng.ge, rng.gt, rng.le, rng.lt) if b is not None] if rng else []
    if typ is int:
        return st.sampled_from([v for b in bounds for v in (b - 1, b, b + 1)] + [0, -1, 10**30])
    if typ is float:
        near = [v for b in bounds for v in (float(b), math.nextafter(b, -math.inf), math.nextafter(b, math.inf))]
        return st.sampled_from(near + [0.0, -0.0, -1.0, 1e308, -1e308, 5e-324])
    return BAD


#: A valid config with one or two values made bad: not finite, on or past a bound, of another type.
FEW_BAD = st.tuples(
    VALID,
    st.lists(
        st.sampled_from(sorted(LEAVES)).flatmap(
            lambda key: st.tuples(st.just(key), st.one_of(NONFINITE, _edges(key), BAD))
        ),
        min_size=1,
        max_size=2,
    ),
).map(lambda t: functools.reduce(lambda data, kv: _set(data, *kv), t[1], t[0]))
#: A config valid but for one float that is not finite (inf passes every lower bound: only finiteness stops it).
ONE_NONFINITE = st.tuples(CONSISTENT, st.sampled_from(FLOAT_KEYS), NONFINITE).map(lambda t: _set(*t))
CONFIGS = st.one_of(MIXED, VALID, FEW_BAD, ONE_NONFINITE)


def _get(cfg, key):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _assert_valid(cfg):
    """Every number finite and within its declared range (checked here, not by the config's own code)."""
    assert isinstance(cfg, WorldConfig)
    for key, (typ, rng) in LEAVES.items():
        v = _get(cfg, key)
        if typ is int:
            assert isinstance(v, int) and not isinstance(v, bool), key
        elif typ is float:
            assert isinstance(v, float) and math.isfinite(v), (key, v)
        if rng is not None:
            assert rng.ge is None or v >= rng.ge, (key, v)
            assert rng.gt is None or v > rng.gt, (key, v)
            assert rng.le is None or v <= rng.le, (key, v)
            assert rng.lt is None or v < rng.lt, (key, v)
    conditions = cfg.scene.conditions
    assert conditions and all(len(c) == 3 and all(math.isfinite(x) for x in c) for c in conditions), conditions
    assert cfg.trajopt.min_step_mult <= cfg.trajopt.max_step_mult
    assert cfg.trajopt.min_eta <= cfg.trajopt.max_eta
    assert cfg.algorithm.mode != "mdgps" or cfg.camera.width == cfg.camera.height >= 31


def _spellings(text: str) -> set[str]:
    """How a message may write ``text``: as it is, or as inside ``repr``."""
    return {s for s in (text, repr(text)[1:-1]) if s}


def _assert_one_line_naming(exc, names: set[str]):
    message = str(exc)
    assert isinstance(exc, WgpsError)
    assert message and len(message.splitlines()) == 1, message
    assert any(s in message for name in names for s in _spellings(name)), (message, names)


def _paths(data, prefix=""):
    """Every key path of a nested dict, as a config message writes it (``sim.substeps``, ``sim.'substeps'``)."""
    for key, value in data.items():
        name = key if isinstance(key, str) else repr(key)
        yield prefix + name
        yield prefix + repr(key)
        if isinstance(value, dict):
            yield from _paths(value, f"{prefix}{name}.")


@FUZZ
@given(CONFIGS)
@example({"sim": {"control_hz": 2.2250738585e-313}})  # a subnormal rate: 1 / control_hz is inf
@example({"sim": {"control_hz": 1.0}})  # too slow for the grasp keys' rule, which must name it too
def test_generated_configs_are_valid_or_one_line_naming_a_key(data):
    try:
        cfg = from_dict(WorldConfig, data).validate()
    except WgpsError as exc:
        event("rejected")
        _assert_one_line_naming(exc, set(_paths(data)))
    else:
        event("valid")
        _assert_valid(cfg)


KEY_TEXT = st.one_of(
    st.sampled_from(list(LEAVES) + SECTIONS),
    st.sampled_from(list(LEAVES)).map(lambda k: k + ".x"),  # a key path through a scalar
    st.sampled_from(list(LEAVES)).map(lambda k: k.replace(".", "..")),
    st.text(alphabet="abcs._-= ", max_size=12),
    st.text(max_size=10),
)
VALUE_TEXT = st.one_of(
    st.sampled_from(
        ["nan", "-nan", "inf", "-inf", "-1", "0", "1", "0.5", "1e999", "1e-400", "true", "yes", "[[0,0,0]]"]
        + ["[[0, 0, nan]]", "[[1,2]]", "[[0,0,inf],[0,0,0]]", "[", "[]", "{a=1}", "cube, sphere", "cpu", "cuda:0"]
        + ["mdgps", "fitted", "", "=", "-", "99999999999999999999999", "1" * 5000, "[" * 50]
    ),
    st.text(max_size=12),
    st.integers().map(str),
    st.floats().map(repr),
)


def _cli_text(value) -> str:
    """A valid value as typed on the command line."""
    if isinstance(value, bool):
        return str(value).lower()
    return json.dumps(value, ensure_ascii=False) if isinstance(value, list) else str(value)


#: A real key and a value within its type and range (as text); together they may break a rule between fields.
VALID_ARG = st.sampled_from(sorted(LEAVES)).flatmap(
    lambda key: _valid(key, *LEAVES[key]).map(lambda value: ["--" + key, _cli_text(value)])
)
#: Valid values for keys that a rule ties together.
RELATED_ARGS = st.sampled_from(
    [("trajopt.min_step_mult", "trajopt.max_step_mult"), ("trajopt.min_eta", "trajopt.max_eta")]
    + [("algorithm.mode", "camera.width"), ("camera.width", "camera.height")]
).flatmap(
    lambda keys: st.tuples(*(_valid(key, *LEAVES[key]) for key in keys)).map(
        lambda values: [arg for key, value in zip(keys, values) for arg in ("--" + key, _cli_text(value))]
    )
)
ARG_GROUPS = st.one_of(
    VALID_ARG,
    RELATED_ARGS,
    st.tuples(st.sampled_from(FLOAT_KEYS), NONFINITE).map(lambda kv: [f"--{kv[0]}={kv[1]}"]),
    st.tuples(KEY_TEXT, VALUE_TEXT).map(lambda kv: ["--" + kv[0], kv[1]]),
    st.tuples(KEY_TEXT, VALUE_TEXT).map(lambda kv: [f"--{kv[0]}={kv[1]}"]),
    KEY_TEXT.map(lambda k: ["--" + k]),  # no value
    st.text(max_size=10).map(lambda t: [t]),  # anything else on the command line
)
ARGVS = st.one_of(ARG_GROUPS, st.lists(ARG_GROUPS, max_size=5).map(lambda groups: [a for g in groups for a in g]))


def _argv_names(argv):
    """The texts an override error may name: each argument, its key part, the names in it."""
    for arg in argv:
        key = arg.split("=", 1)[0]
        yield from (arg, arg[2:], key, key[2:], *key.lstrip("-").split("."))


@FUZZ
@given(ARGVS)
@example(["--sim.control_hz", "2.2250738585e-313"])  # once drawn: the message named only grasp.mujoco_*
@example(["--sim.control_hz", "1"])
def test_generated_overrides_are_valid_or_one_line_naming_a_key(argv):
    try:
        rest, overrides = split_cli_overrides(argv)
        cfg = load_config(WorldConfig, None, overrides)
    except WgpsError as exc:
        event("rejected")
        _assert_one_line_naming(exc, set(_argv_names(argv)))
    else:
        event("valid")
        _assert_valid(cfg)
        assert all(arg in argv for arg in rest)


# -- the training command on bad config files ----------------------------------------------------------

BAD_FILES = {
    "nan": ({"bad.toml": "[sim]\ncontrol_hz = nan\n"}, "error: config key 'sim.control_hz' = nan: must be a finite"),
    "negative_kl_step": (
        {"bad.toml": "[trajopt]\nkl_step = -0.2\n"},
        "error: config key 'trajopt.kl_step' = -0.2: must be a finite number > 0",
    ),
    "base_cycle": (
        {"bad.toml": 'base = "../cfg/other.toml"\n', "other.toml": 'base = "../cfg/bad.toml"\n'},
        "its base configs form a cycle (bad.toml -> other.toml -> bad.toml)",
    ),
    "unknown_key": (
        {"bad.toml": "[trajopt]\nkl_stepp = 0.1\n"},
        "error: unknown config key trajopt.'kl_stepp' (did you mean 'kl_step'?)",
    ),
}


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Every case of :data:`BAD_FILES` through ``wgps train``, all at once (each is mostly imports)."""
    root = tmp_path_factory.mktemp("bad_configs")
    env = dict(os.environ)
    t0, cpu_before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    started = {}
    for name, (files, _) in BAD_FILES.items():
        cfg = root / name / "cfg"
        cfg.mkdir(parents=True)
        for fname, text in files.items():
            (cfg / fname).write_text(text)
        out = root / name / "run"
        cmd = [sys.executable, "-m", "wgps", "train", "--out", str(out), "--config", str(cfg / "bad.toml")]
        proc = subprocess.Popen(
            cmd, cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        started[name] = (proc, out)
    runs = {}
    for name, (proc, out) in started.items():
        stdout, stderr = proc.communicate(timeout=180)
        runs[name] = (proc.returncode, stdout, stderr, out.exists())
    cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = sum(getattr(cpu_after, f) - getattr(cpu_before, f) for f in ("ru_utime", "ru_stime"))
    return runs, cpu / len(started), time.perf_counter() - t0


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_train_rejects_bad_config_in_one_line(bad_runs, case):
    runs, cpu_per_run, wall = bad_runs
    returncode, stdout, stderr, out_made = runs[case]
    lines = stderr.splitlines()
    assert returncode == 2, stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in stderr, stderr[-2000:]
    assert BAD_FILES[case][1] in lines[0], lines[0]
    # Rejected at load: no run folder, nothing printed, no simulation (the NaN used to run 46 s first). Each
    # run is its imports (~3.5 s of CPU here); CPU time, unlike wall time, does not grow on a busy machine.
    assert not out_made and stdout == ""
    assert cpu_per_run < 15, f"{cpu_per_run:.1f} s of CPU per rejected run ({wall:.0f} s wall for all four)"
