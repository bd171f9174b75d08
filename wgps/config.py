"""Typed configuration: one dataclass per concern, loaded from TOML, overridable from the command line.

A TOML file has one table per concern (``[scene]``, ``[sim]``, ``[dynamics]``, ...) plus top-level
scalars (``seed``). On the command line, ``--sim.substeps 32`` overrides one field. Unknown keys,
wrongly typed values and values outside a field's ``Literal`` choices raise :class:`ConfigError`
naming the key. :func:`config_help` lists every key; :func:`from_snapshot` reads the configs that
older versions saved with their runs.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import json
import textwrap
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from wgps.errors import WgpsError

#: Repository root (holds ``scenes/`` and ``configs/``).
PROJECT_ROOT = Path(__file__).resolve().parent.parent


class ConfigError(WgpsError):
    """A configuration key or value is wrong."""


@dataclass
class SceneConfig:
    """What is simulated: the USD stage and the target object."""

    stage: str = "scenes/task.usda"
    """USD stage of the task (table, camera, lights, robot reference, object placement)."""
    object: str = ""
    """Target object: a name in scenes/objects (cylinder, cube, sphere, duck, nut, mechanical_part) or a
    mesh/USD file path (STL/OBJ/PLY/USD); empty keeps the stage's own object."""
    object_scale: float = 1.0
    """Uniform scale applied to a user-supplied mesh file (mesh units -> metres)."""
    object_mass: float = 0.1
    """Mass [kg] given to a user-supplied mesh file."""
    conditions: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0, 0.0]])
    """Object placements (conditions) as [dx, dy, yaw]: offsets [m] from the stage's placement and yaw [rad]."""


@dataclass
class SimConfig:
    """How Newton simulates the scene."""

    device: str = "cpu"
    """Warp device: "cpu", "cuda" or "cuda:N"."""
    solver: Literal["featherstone"] = "featherstone"
    """Physics solver of the episode and the grasp ("featherstone"; differentiable)."""
    control_hz: float = 40.0
    """Control rate [Hz]: one torque command per control step."""
    horizon: int = 100
    """Episode length T [control steps]."""
    substeps: int = 16
    """Physics substeps per control step during the episode."""
    collide_every: int = 1
    """Run collision detection every this many episode substeps (the grasp phase always runs it every substep)."""
    grasp_substeps: int = 64
    """Physics substeps per control step while closing, lifting and returning (contact-rich)."""
    armature: float = 0.1
    """Rotor inertia added to each arm joint [kg m^2] (stabilises Featherstone; Baxter's motors have it)."""
    finger_armature: float = 0.05
    """Added inertia of each finger joint [kg]."""
    use_tile_gemm: bool = True
    """Featherstone's tiled solve (~3x faster for many worlds)."""
    contact_ke: float = 1.0e4
    """Contact normal stiffness [N/m]."""
    contact_kd: float = 1.0
    """Contact normal damping [N s/m]."""
    contact_kf: float = 60.0
    """Contact tangential (viscous) friction coefficient [N s/m] of the grasp phase; the lever on slip
    (STACK_NOTES). Stable while (contacts x kf x dt_substep / object mass) stays below ~1."""
    episode_contact_kf: float = 5.0
    """The same during the episode, whose coarser substeps need a smaller kf for an object resting on the table."""
    contact_mu: float = 1.0
    """Coulomb friction coefficient (caps the tangential force)."""
    gravity_compensation: bool = True
    """Add g(q) to the commanded torques, as Baxter's controller does; actions are torques on top of it."""


@dataclass
class GripperConfig:
    """The parallel gripper's actuation."""

    grip_force: float = 10.0
    """Closing force of each finger [N]."""
    finger_kp: float = 400.0
    """Stiffness of the finger position hold while open [N/m]."""
    finger_kd: float = 20.0
    """Finger damping [N s/m] (limits closing speed to grip_force / finger_kd)."""
    pad_tilt_deg: float = 0.0
    """Inward tilt of each finger [deg]: a V-jaw whose squeeze also lifts a round object."""


@dataclass
class GraspConfig:
    """The grasp routine run after an episode, and its success check."""

    close_steps: int = 16
    """Control steps to close the fingers."""
    return_steps: int = 40
    """Control steps to bring the arm back to its initial configuration."""
    hold_steps: int = 10
    """Control steps held at the initial configuration before judging."""
    arm_kp: float = 300.0
    """Joint stiffness of the arm's position hold during the return [N m/rad]."""
    arm_kd: float = 30.0
    """Joint damping of the arm's position hold during the return [N m s/rad]."""
    min_lift: float = 0.05
    """Success: the object's lowest point must be this far above the table [m]."""
    max_offset: float = 0.06
    """Success: the object's centre must be within this distance of the grasp centre [m]."""


@dataclass
class CameraConfig:
    """The fixed camera's image."""

    width: int = 150
    """Image width [px]."""
    height: int = 150
    """Image height [px]."""
    shadows: bool = False
    """Ray-traced shadows (about twice the render time)."""


@dataclass
class DynamicsConfig:
    """How the linear-Gaussian dynamics are obtained from samples."""

    kind: Literal["analytic", "fitted", "analytic+fitted"] = "analytic"
    """"analytic" (Newton's differentiable step), "fitted" (GPS's regression with a GMM prior) or "analytic+fitted"."""
    analytic_mode: Literal["tape", "fd"] = "tape"
    """Analytic Jacobians by "tape" (reverse mode, wp.Tape) or "fd" (batched one-sided finite differences)."""
    fd_eps: float = 1e-3
    """Perturbation of the "fd" mode [rad, rad/s, N m]."""
    covar_floor: float = 1e-6
    """Added to the analytic model's residual covariance (its noise estimate)."""
    buffer_trajectories: int = 20
    """Fitted: recent trajectories kept for the GMM prior."""
    min_samples_per_cluster: int = 20
    """Fitted: mixture points per cluster at least."""
    max_clusters: int = 50
    """Fitted: mixture clusters at most."""
    prior_strength: float = 1.0
    """Fitted: weight of the GMM prior."""
    regularization: float = 1e-6
    """Fitted: ridge added to the (x, u) block of the joint covariance."""
    em_iterations: int = 100
    """Fitted: EM iterations of the mixture fit."""
    analytic_prior_samples: float = 20.0
    """analytic+fitted: weight of the analytic prior, in pseudo-samples."""


@dataclass
class CostConfig:
    """Weights of the study's cost (PAPER.md, section Cost)."""

    w_l2: float = 10.0
    """Quadratic distance weight (pulls the gripper in from far away)."""
    w_log: float = 1.0
    """Log distance weight (rewards precise placement)."""
    w_u: float = 1.0
    """Action weight on |u|^2 [per (N m)^2]."""
    w_g: float = 1.0
    """Grasp term weight."""
    alpha: float = 1e-5
    """Offset inside the log [m^2]."""
    grasp_success: float = -10.0
    """C_grasp of a successful grasp."""
    grasp_failure: float = 1.0
    """C_grasp of a failed grasp."""
    final_multiplier: float = 1.0
    """Weight of the distance terms at the last step relative to the others (GPS's wp_final_multiplier)."""
    lqr_hessian: Literal["exact", "gauss_newton"] = "gauss_newton"
    """Hessian the LQR step uses: "exact", or "gauss_newton" (drops the log term's negative radial curvature)."""


@dataclass
class TrajOptConfig:
    """Settings of the KL-constrained LQR step."""

    kl_step: float = 0.2
    """Base KL bound per time step (GPS's kl_step); the bound is kl_step x step multiplier x T."""
    min_step_mult: float = 0.01
    """Lower bound of the step multiplier."""
    max_step_mult: float = 10.0
    """Upper bound of the step multiplier."""
    min_eta: float = 1e-8
    """Smallest dual variable tried."""
    max_eta: float = 1e16
    """Largest dual variable before giving up."""
    max_dual_iterations: int = 50
    """Dual (eta) search iterations at most."""
    entropy_multiplier: float = 1e-4
    """GPS's max-entropy term: the cost is divided by (eta + this)."""
    init_var: float = 1.0
    """Variance of the initial controller's torque noise [(N m)^2]."""
    init_pd_omega: float = 2.0
    """Natural frequency [rad/s] of the initial controller's PD hold of the initial pose."""


@dataclass
class AlgorithmConfig:
    """The outer loop."""

    mode: Literal["trajopt", "mdgps"] = "trajopt"
    """"trajopt": controllers per condition only (the C-step alone); "mdgps": with the CNN policy."""
    iterations: int = 10
    """Iterations of sample -> fit dynamics -> C-step (-> S-step)."""
    frozen_conv_iterations: int = 15
    """MDGPS: the first iterations train the policy with the conv layers frozen (motor-skill pre-training)."""
    objects: list[str] = field(default_factory=list)
    """MDGPS training objects (catalogue names or mesh paths); empty: scene.object. Samples split evenly."""
    sample_on: Literal["policy", "controllers"] = "policy"
    """MDGPS: draw samples from the "policy" (after the first iteration) or from the "controllers"."""
    samples_per_condition: int = 5
    """Trajectories sampled per condition per iteration (batched as worlds), split between the objects."""
    initial_state_var: float = 1e-6
    """Floor of the initial-state covariance."""


@dataclass
class PolicyConfig:
    """The policy and its S-step (supervised regression onto the controllers)."""

    sstep_iterations: int = 400
    """Adam steps per S-step while the conv layers are frozen (fully connected part only)."""
    full_sstep_iterations: int = 150
    """Adam steps per S-step once the whole network trains (each step runs the conv layers)."""
    batch_size: int = 64
    """Time steps per Adam step."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: float = 1e-4
    """L2 weight decay of Adam."""
    linearization_prior: float = 1.0
    """Weight [samples] of the pooled regression prior in the policy's linear-Gaussian fit."""


@dataclass
class VisionConfig:
    """Vision pre-training: the rendered dataset and the network whose conv layers start the policy."""

    images: int = 2000
    """Images in the dataset (primitives at random placements, arm at random)."""
    epochs: int = 20
    """Training epochs."""
    batch_size: int = 64
    """Images per Adam step."""
    lr: float = 1e-3
    """Adam learning rate."""
    conv1_init: str = ""
    """File with first-layer weights [32, 3, 7, 7] (e.g. cut from an ImageNet net); empty: random."""
    dir: str = "runs/vision"
    """Where the dataset and the trained net are kept and reused (keyed by the settings that make them)."""


@dataclass
class WorldConfig:
    """The whole configuration; the world reads seed, scene, sim, gripper, grasp and camera."""

    seed: int = 0
    """Random seed of placements and noise."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    trajopt: TrajOptConfig = field(default_factory=TrajOptConfig)
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)

    def validate(self) -> WorldConfig:
        s = self.sim
        for name in ("substeps", "grasp_substeps", "horizon", "collide_every"):
            if getattr(s, name) < 1:
                raise ConfigError(f"sim.{name} must be >= 1, got {getattr(s, name)}")
        if s.control_hz <= 0:
            raise ConfigError(f"sim.control_hz must be > 0, got {s.control_hz}")
        if not s.device.startswith(("cpu", "cuda")):
            raise ConfigError(f"sim.device = {s.device!r}: expected 'cpu', 'cuda' or 'cuda:N'")
        for c in self.scene.conditions:
            if len(c) != 3:
                raise ConfigError(f"scene.conditions entries are [dx, dy, yaw], got {c}")
        if self.scene.object_scale <= 0 or self.scene.object_mass <= 0:
            raise ConfigError("scene.object_scale and scene.object_mass must be > 0")
        a = self.algorithm
        if not 0 <= a.frozen_conv_iterations:
            raise ConfigError(f"algorithm.frozen_conv_iterations must be >= 0, got {a.frozen_conv_iterations}")
        if self.algorithm.iterations < 1 or self.algorithm.samples_per_condition < 2:
            raise ConfigError("algorithm.iterations must be >= 1 and algorithm.samples_per_condition >= 2")
        if self.camera.width < 8 or self.camera.height < 8:
            raise ConfigError("camera.width and camera.height must be >= 8")
        return self


# -- loading -----------------------------------------------------------------------------------

T = typing.TypeVar("T")

#: Dotted keys that older versions had and saved in their config snapshots (``config.json``, a
#: ``policy.pt``'s "config"). :func:`from_snapshot` drops them; a TOML file or an override that
#: sets one is still rejected, since it would silently have no effect.
RETIRED_KEYS = frozenset({"algorithm.eval_rollouts"})


def _field_types(cls) -> dict[str, typing.Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _unknown(key: str, where: str, known: list[str]) -> ConfigError:
    if where + key in RETIRED_KEYS:
        hint = " (retired: it no longer has any effect)"
    elif close := difflib.get_close_matches(key, known, n=1):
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
            return float(value)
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
            except tomllib.TOMLDecodeError:
                raise ConfigError(f"config key {key!r}: cannot parse {value!r} as a list") from None
        if isinstance(value, list):
            (inner,) = typing.get_args(typ)
            return [_coerce(v, inner, key) for v in value]
    raise ConfigError(f"config key {key!r} expects {getattr(typ, '__name__', typ)}, got {value!r}")


def from_dict(cls: type[T], data: dict, where: str = "") -> T:
    """Build dataclass ``cls`` from a nested dict, rejecting unknown keys and wrong types."""
    types = _field_types(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in types:
            raise _unknown(key, where, list(types))
        typ = types[key]
        if dataclasses.is_dataclass(typ):
            if not isinstance(value, dict):
                raise ConfigError(f"config key {where}{key!r} must be a table")
            kwargs[key] = from_dict(typ, value, f"{where}{key}.")
        else:
            kwargs[key] = _coerce(value, typ, where + key)
    return cls(**kwargs)


def _without_retired(data: dict, where: str = "") -> dict:
    return {
        k: _without_retired(v, f"{where}{k}.") if isinstance(v, dict) else v
        for k, v in data.items()
        if where + k not in RETIRED_KEYS
    }


def from_snapshot(cls: type[T], data: dict) -> T:
    """Build ``cls`` from a saved config snapshot (:func:`to_dict` of an older version): as :func:`from_dict`,
    but the :data:`RETIRED_KEYS` it may hold are dropped. ``data`` is left as it is."""
    return from_dict(cls, _without_retired(data))


def to_dict(cfg) -> dict:
    """The config as plain nested dicts (for snapshots)."""
    return dataclasses.asdict(cfg)


def resolve_path(path: str | Path) -> Path:
    """A path as given (absolute, or relative to the working directory), else relative to the project root."""
    p = Path(path).expanduser()
    if p.is_absolute() or p.exists():
        return p
    return PROJECT_ROOT / p


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_toml(path: str | Path, _seen: tuple = ()) -> dict:
    """A TOML config; a top-level ``base = "other.toml"`` (relative to this file) is loaded first and overridden."""
    p = resolve_path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(p, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
    base = data.pop("base", None)
    if base is None:
        return data
    if p in _seen:
        raise ConfigError(f"config file {path}: its base configs form a cycle")
    return _merge(load_toml(p.parent / base, _seen + (p,)), data)


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``section.key=value`` (or ``section.key value`` pairs already joined) to a nested dict."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like section.key=value")
        dotted, value = item.split("=", 1)
        parts = dotted.lstrip("-").split(".")
        node = data
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {dotted!r}: {part!r} is not a table")
        node[parts[-1]] = value
    return data


def split_cli_overrides(argv: list[str]) -> tuple[list[str], list[str]]:
    """Separate ``--section.key value`` / ``--section.key=value`` overrides from the other arguments."""
    rest, overrides = [], []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg.startswith("--") and "." in arg.split("=", 1)[0]:
            if "=" in arg:
                overrides.append(arg[2:])
            elif i + 1 < len(argv):
                overrides.append(f"{arg[2:]}={argv[i + 1]}")
                i += 1
            else:
                raise ConfigError(f"override {arg} has no value")
        else:
            rest.append(arg)
        i += 1
    return rest, overrides


def load_config(cls: type[T], path: str | Path | None = None, overrides: list[str] | None = None) -> T:
    """Load ``cls`` from a TOML file (or defaults) with command-line overrides, validated."""
    data = load_toml(path) if path else {}
    data = apply_overrides(data, overrides or [])
    cfg = from_dict(cls, data)
    validate = getattr(cfg, "validate", None)
    return validate() if validate else cfg


# -- help --------------------------------------------------------------------------------------


@functools.cache
def _docstrings(cls) -> tuple[str, dict[str, str]]:
    """(class docstring, {field: attribute docstring}) of dataclass ``cls``, each joined into one line.

    Python keeps no attribute docstrings (the string literal after a field), so they are read from the
    source, as tyro does.
    """
    (node,) = ast.parse(textwrap.dedent(inspect.getsource(cls))).body
    docs = {}
    for stmt, after in zip(node.body, node.body[1:]):
        if (
            isinstance(stmt, ast.AnnAssign)
            and isinstance(stmt.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[stmt.target.id] = " ".join(after.value.value.split())
    return " ".join((ast.get_docstring(node) or "").split()), docs


def _type_name(typ) -> str:
    origin = typing.get_origin(typ)
    if origin is Literal:
        return "{" + ",".join(map(str, typing.get_args(typ))) + "}"
    if origin is list:
        return f"list[{_type_name(typing.get_args(typ)[0])}]"
    return typ.__name__


def _help_lines(cls, default, prefix: str) -> list[str]:
    heading, docs = _docstrings(cls)
    lines = [f"[{prefix.rstrip('.')}] {heading}" if prefix else heading]
    sections = []
    for name, typ in _field_types(cls).items():
        value = getattr(default, name)
        if dataclasses.is_dataclass(typ):
            sections.append((typ, value, f"{prefix}{name}."))
        else:
            lines.append(f"  --{prefix}{name} {_type_name(typ)} (default: {json.dumps(value)})")
            lines.append(f"      {docs.get(name, '')}")
    for section in sections:
        lines += ["", *_help_lines(*section)]
    return lines


def config_help(cls: type = WorldConfig) -> str:
    """Every config key of ``cls`` as ``--section.key`` with its type, its default (as a TOML value) and its
    docstring; top-level scalars first, then one group per section headed by the section's docstring."""
    return "\n".join(_help_lines(cls, cls(), ""))
