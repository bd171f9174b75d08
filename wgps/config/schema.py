"""The configuration's schema: one dataclass per concern, each field's type, default, :class:`Range` and
docstring, and :meth:`WorldConfig.validate`, which checks a config against them (the field-by-field
checks and :class:`Range` itself: :mod:`wgps.config.fields`).

No file I/O and no TOML parser here: reading TOML files, command-line overrides and saved snapshots is
:mod:`wgps.config.load`; the printed reference (``wgps config``) is :mod:`wgps.config.reference`. Numbers
declare their interval with the field (``Annotated[int, Range(ge=1)]``); every float must be finite; a
wrong value raises :class:`ConfigError`, one line naming the key, the value, the rule and the fix.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from wgps.config.fields import (
    ConfigError,
    Range,
    _bad,
    _check_fields,
    _finite,
    _fix,
    _is_number,
    _ordered,
    _seconds,
    _show,
)

#: Repository root (holds ``scenes/`` and ``configs/``).
PROJECT_ROOT = Path(__file__).resolve().parent.parent.parent


@dataclass
class SceneConfig:
    """What is simulated: the USD stage and the target object."""

    stage: str = "scenes/task.usda"
    """USD stage of the task (table, camera, lights, robot reference, object placement)."""
    object: str = ""
    """Target object: a name in scenes/objects (cylinder, cube, sphere, duck, nut, mechanical_part) or a
    mesh/USD file path (STL/OBJ/PLY/USD); empty keeps the stage's own object."""
    object_scale: Annotated[float, Range(gt=0)] = 1.0
    """Uniform scale applied to a user-supplied mesh file (mesh units -> metres)."""
    object_mass: Annotated[float, Range(gt=0)] = 0.1
    """Mass [kg] given to a user-supplied mesh file."""
    conditions: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0, 0.0]])
    """Object placements (conditions) as [dx, dy, yaw]: offsets [m] from the stage's placement and yaw [rad]."""


@dataclass
class SimConfig:
    """How Newton simulates the scene."""

    device: str = "cpu"
    """Warp device: "cpu", "cuda" or "cuda:N"."""
    solver: Literal["featherstone"] = "featherstone"
    """Physics solver of the episode ("featherstone"; differentiable); the grasp routine's is grasp.solver."""
    control_hz: Annotated[float, Range(gt=0)] = 40.0
    """Control rate [Hz]: one torque command per control step."""
    horizon: Annotated[int, Range(ge=2)] = 100
    """Episode length T [control steps] (the dynamics need one transition at least)."""
    substeps: Annotated[int, Range(ge=1)] = 16
    """Physics substeps per control step during the episode."""
    collide_every: Annotated[int, Range(ge=1)] = 1
    """Run collision detection every this many episode substeps (the grasp phase always runs it every substep)."""
    grasp_substeps: Annotated[int, Range(ge=1)] = 64
    """Physics substeps per control step while closing, lifting and returning on Featherstone (grasp.solver)."""
    armature: Annotated[float, Range(ge=0)] = 0.1
    """Rotor inertia added to each arm joint [kg m^2] (stabilises Featherstone; Baxter's motors have it)."""
    finger_armature: Annotated[float, Range(ge=0)] = 0.05
    """Added inertia of each finger joint [kg]."""
    graph_capture: bool = True
    """Replay each control step's substeps, and the tape linearisation's backward passes, from captured Warp
    graphs (the same numbers, less launch overhead)."""
    use_tile_gemm: bool = True
    """Featherstone's tiled solve (~3x faster for many worlds)."""
    contact_ke: Annotated[float, Range(gt=0)] = 1.0e4
    """Contact normal stiffness of the robot's shapes [N/m] (a pair's stiffness is the mean of its two shapes')."""
    object_contact_ke_per_kg: Annotated[float, Range(gt=0)] = 2.0e4
    """Contact normal stiffness of the object and the table per kg of the object's mass [N/m/kg]: one contact
    frequency for every part, so light parts resting on many contact points stay stable (contact_ke: the robot's)."""
    contact_kd: Annotated[float, Range(ge=0)] = 1.0
    """Contact normal damping [N s/m]."""
    contact_kf: Annotated[float, Range(ge=0)] = 60.0
    """Contact tangential (viscous) friction coefficient [N s/m] of the grasp phase on Featherstone; the lever on slip
    (docs/world.md). Stable while (contacts x kf x dt_substep / object mass) stays below ~1."""
    episode_contact_kf: Annotated[float, Range(ge=0)] = 5.0
    """The same during the episode, whose coarser substeps need a smaller kf for an object resting on the table."""
    contact_mu: Annotated[float, Range(ge=0)] = 1.0
    """Coulomb friction coefficient (caps the tangential force)."""
    gravity_compensation: bool = True
    """Add g(q) to the commanded torques, as Baxter's controller does; actions are torques on top of it."""

    @property
    def control_dt(self) -> float:
        """Length of a control step [s]: 1 / control_hz."""
        return 1.0 / self.control_hz


@dataclass
class GripperConfig:
    """The parallel gripper's actuation."""

    grip_force: Annotated[float, Range(gt=0)] = 10.0
    """Closing force of each finger [N]."""
    finger_kp: Annotated[float, Range(ge=0)] = 400.0
    """Stiffness of the finger position hold while open [N/m]."""
    finger_kd: Annotated[float, Range(ge=0)] = 20.0
    """Finger damping [N s/m] (limits closing speed to grip_force / finger_kd)."""
    pad_tilt_deg: Annotated[float, Range(ge=0, le=40)] = 0.0
    """Inward tilt of each finger [deg]: a V-jaw whose squeeze also lifts a round object (near 43 the tips meet)."""


@dataclass
class GraspConfig:
    """The grasp routine run after an episode, and its success check."""

    solver: Literal["mujoco", "featherstone"] = "mujoco"
    """Solver of the grasp routine, which is never differentiated: "mujoco" (MuJoCo's Coulomb friction
    cones hold a part without creep) or "featherstone" (the episode's solver; its friction creeps)."""
    mujoco_substeps: Annotated[int, Range(ge=1)] = 8
    """Physics substeps per control step of the grasp routine on MuJoCo (Featherstone's: sim.grasp_substeps)."""
    mujoco_timeconst: Annotated[float, Range(gt=0)] = 0.01
    """MuJoCo's contact time constant [s] (solref, critically damped); at least two substeps."""
    descend: bool = True
    """Before closing, where the jaw ended above the grasping posture's height (by at most descend_max),
    level it (approach straight down) and lower it to that height, keeping the xy and yaw the episode ended
    with: the height comes from the table and the primitive, which a wrong object pose (in the table plane)
    does not change; the controller is left to find the object in the plane."""
    descend_max: Annotated[float, Range(ge=0)] = 0.02
    """Farthest the jaw may end above the grasping posture's height for the descent [m]; from higher it
    closes where it is (an episode that ended that far up did not reach the part)."""
    descend_steps: Annotated[int, Range(ge=1)] = 12
    """Control steps of that descent (a cosine blend of the arm's joint targets)."""
    close_steps: Annotated[int, Range(ge=1)] = 16
    """Control steps to close the fingers."""
    return_steps: Annotated[int, Range(ge=1)] = 40
    """Control steps to bring the arm back to its initial configuration."""
    hold_steps: Annotated[int, Range(ge=0)] = 40
    """Control steps held at the initial configuration before judging (40: 1 s at 40 Hz)."""
    arm_kp: Annotated[float, Range(ge=0)] = 300.0
    """Joint stiffness of the arm's position hold during the return [N m/rad]."""
    arm_kd: Annotated[float, Range(ge=0)] = 30.0
    """Joint damping of the arm's position hold during the return [N m s/rad]."""
    min_lift: Annotated[float, Range(ge=0)] = 0.05
    """Success: the object's lowest point must be this far above the table [m]."""
    max_offset: Annotated[float, Range(gt=0)] = 0.06
    """The object is in the hand when its centre is within this distance of the grasp centre [m] (for
    "lifted": at the end; for "held": once the fingers closed, which tells a miss from a drop)."""
    judgement: Literal["held", "lifted"] = "held"
    """Success: "held" (lifted clear of the table by min_lift, between the finger pads at the end, moved
    less than max_slip in the hand over the return and hold, and less than max_push on the table before
    the fingers closed; results/protocol) or "lifted" (the judgement before 2026-12-24: lifted by min_lift, its centre
    within max_offset of the grasp centre at the end, with hold_steps = 10)."""
    max_slip: Annotated[float, Range(gt=0)] = 0.01
    """Success ("held"): farthest the object may move in the gripper frame from closed to the end [m]."""
    max_push: Annotated[float, Range(gt=0)] = 0.02
    """Success ("held"): farthest the object may move on the table before the fingers close [m]."""


@dataclass
class CameraConfig:
    """The fixed camera's image."""

    width: Annotated[int, Range(ge=8)] = 150
    """Image width [px]."""
    height: Annotated[int, Range(ge=8)] = 150
    """Image height [px]; MDGPS needs a square image of at least 31 px (its conv layers)."""
    shadows: bool = False
    """Ray-traced shadows (about twice the render time)."""


@dataclass
class DynamicsConfig:
    """How the linear-Gaussian dynamics are obtained from samples."""

    kind: Literal["analytic", "fitted", "analytic+fitted"] = "analytic"
    """"analytic" (Newton's differentiable step), "fitted" (GPS's regression with a GMM prior) or "analytic+fitted"."""
    analytic_mode: Literal["tape", "fd"] = "tape"
    """Analytic Jacobians by "tape" (reverse mode, wp.Tape) or "fd" (batched one-sided finite differences)."""
    fd_eps: Annotated[float, Range(gt=0)] = 1e-3
    """Perturbation of the "fd" mode [rad, rad/s, N m]."""
    covar_floor: Annotated[float, Range(ge=0)] = 1e-6
    """Added to the analytic model's residual covariance (its noise estimate)."""
    buffer_trajectories: Annotated[int, Range(ge=1)] = 20
    """Fitted: recent trajectories kept for the GMM prior."""
    min_samples_per_cluster: Annotated[int, Range(ge=1)] = 20
    """Fitted: mixture points per cluster at least."""
    max_clusters: Annotated[int, Range(ge=2)] = 50
    """Fitted: mixture clusters at most."""
    prior_strength: Annotated[float, Range(ge=0)] = 1.0
    """Fitted: weight of the GMM prior."""
    regularization: Annotated[float, Range(ge=0)] = 1e-6
    """Fitted: ridge added to the (x, u) block of the joint covariance."""
    em_iterations: Annotated[int, Range(ge=1)] = 100
    """Fitted: EM iterations of the mixture fit."""
    analytic_prior_samples: Annotated[float, Range(ge=0)] = 20.0
    """analytic+fitted: weight of the analytic prior, in pseudo-samples."""


@dataclass
class CostConfig:
    """Weights of the study's cost (the paper's cost: eef points, torques, grasp)."""

    w_l2: Annotated[float, Range(ge=0)] = 10.0
    """Quadratic distance weight (pulls the gripper in from far away)."""
    w_log: Annotated[float, Range(ge=0)] = 1.0
    """Log distance weight (rewards precise placement)."""
    w_u: Annotated[float, Range(ge=0)] = 1.0
    """Action weight on |u|^2 [per (N m)^2]."""
    w_g: Annotated[float, Range(ge=0)] = 1.0
    """Grasp term weight."""
    alpha: Annotated[float, Range(gt=0)] = 1e-5
    """Offset inside the log [m^2]."""
    grasp_success: float = -10.0
    """C_grasp of a successful grasp."""
    grasp_failure: float = 1.0
    """C_grasp of a failed grasp."""
    final_multiplier: Annotated[float, Range(ge=0)] = 1.0
    """Weight of the distance terms at the last step relative to the others (GPS's wp_final_multiplier)."""
    lqr_hessian: Literal["exact", "gauss_newton"] = "gauss_newton"
    """Hessian the LQR step uses: "exact", or "gauss_newton" (drops the log term's negative radial curvature)."""


@dataclass
class TrajOptConfig:
    """Settings of the KL-constrained LQR step."""

    kl_step: Annotated[float, Range(gt=0)] = 0.2
    """Base KL bound per time step (GPS's kl_step); the bound is kl_step x step multiplier x T."""
    min_step_mult: Annotated[float, Range(gt=0)] = 0.01
    """Lower bound of the step multiplier."""
    max_step_mult: Annotated[float, Range(gt=0)] = 10.0
    """Upper bound of the step multiplier."""
    min_eta: Annotated[float, Range(gt=0)] = 1e-8
    """Smallest dual variable tried."""
    max_eta: Annotated[float, Range(gt=0)] = 1e16
    """Largest dual variable before giving up."""
    max_dual_iterations: Annotated[int, Range(ge=1)] = 50
    """Dual (eta) search iterations at most."""
    entropy_multiplier: Annotated[float, Range(ge=0)] = 1e-4
    """GPS's max-entropy term: the cost is divided by (eta + this)."""
    init_var: Annotated[float, Range(gt=0)] = 1.0
    """Variance of the initial controller's torque noise [(N m)^2]."""
    init_pd_omega: Annotated[float, Range(ge=0)] = 2.0
    """Natural frequency [rad/s] of the initial controller's PD hold of the initial pose."""


@dataclass
class AlgorithmConfig:
    """The outer loop."""

    mode: Literal["trajopt", "mdgps"] = "trajopt"
    """"trajopt": controllers per condition only (the C-step alone); "mdgps": with the CNN policy."""
    iterations: Annotated[int, Range(ge=1)] = 10
    """Iterations of sample -> fit dynamics -> C-step (-> S-step)."""
    frozen_conv_iterations: Annotated[int, Range(ge=0)] = 15
    """MDGPS: the first iterations train the policy with the conv layers frozen (motor-skill pre-training)."""
    objects: list[str] = field(default_factory=list)
    """MDGPS training objects (catalogue names, mesh paths, part sets such as "parts-primitives"); empty:
    scene.object."""
    objects_per_iteration: Annotated[int, Range(ge=0)] = 0
    """Objects sampled per iteration, drawn at random from algorithm.objects; 0: every one, every iteration."""
    sample_split: Literal["per_object", "shared"] = "per_object"
    """"per_object": samples_per_condition samples per condition of every object; "shared": that many split
    between the objects sampled in an iteration (the study's "half of the samples each", at least 2)."""
    placements: Literal["fixed", "random"] = "fixed"
    """"fixed": the objects at scene.conditions; "random": conditions_per_object placements per object drawn
    afresh every iteration like the test placements (+-placement_spread m, any yaw; MDGPS on the policy)."""
    conditions_per_object: Annotated[int, Range(ge=1)] = 4
    """placements = "random": conditions per object per iteration."""
    placement_spread: Annotated[float, Range(ge=0, le=0.2)] = 0.05
    """placements = "random": offsets up to this [m] in x and y (wgps.evaluate's --spread default)."""
    sample_on: Literal["policy", "controllers"] = "policy"
    """MDGPS: draw samples from the "policy" (after the first iteration) or from the "controllers"."""
    samples_per_condition: Annotated[int, Range(ge=2)] = 5
    """Trajectories sampled per condition per iteration (batched as worlds); see sample_split."""
    initial_state_var: Annotated[float, Range(gt=0)] = 1e-6
    """Floor of the initial-state covariance."""
    pose_error_radius: Annotated[float, Range(ge=0, le=0.2)] = 0.0
    """MDGPS: the policy observes a grasping posture planned from the object position plus an error drawn
    per sample uniformly in a disc of this radius [m] (the cost and controllers keep the true one); 0: off."""
    pose_error_yaw: Annotated[float, Range(ge=0, le=3.1416)] = 0.0
    """MDGPS: and from the object yaw plus an error drawn uniformly in +-this [rad]; 0: off."""
    random_colours: Annotated[float, Range(ge=0, le=1)] = 0.0
    """MDGPS: share of the training samples whose object the camera sees in a random colour (any hue and
    saturation, brightness >= 0.25; one per sample), so the policy cannot take an object's colour for where
    it is; the controllers and the cost never see colour. 0: every object in its own colour (the shipped
    MDGPS configs take 1; the measurements: results/random_colours)."""


@dataclass
class PolicyConfig:
    """The policy and its S-step (supervised regression onto the controllers)."""

    sstep_iterations: Annotated[int, Range(ge=1)] = 400
    """Adam steps per S-step while the conv layers are frozen (fully connected part only)."""
    full_sstep_iterations: Annotated[int, Range(ge=1)] = 150
    """Adam steps per S-step once the whole network trains (each step runs the conv layers)."""
    batch_size: Annotated[int, Range(ge=1)] = 64
    """Time steps per Adam step."""
    lr: Annotated[float, Range(gt=0)] = 1e-3
    """Adam learning rate."""
    weight_decay: Annotated[float, Range(ge=0)] = 1e-4
    """L2 weight decay of Adam."""
    divergence_ratio: Annotated[float, Range(ge=0)] = 10.0
    """An S-step whose loss over its last tenth of Adam steps ends above this many times its first step's,
    or not finite, is undone: the policy keeps its weights from before it (metrics: ``sstep_reverted``); 0:
    never (the S-step that led to it: results/vision_mask/all_frozen_coverage)."""
    linearization_prior: Annotated[float, Range(ge=0)] = 1.0
    """Weight [samples] of the pooled regression prior in the policy's linear-Gaussian fit."""


@dataclass
class RefineConfig:
    """Refinement of the MDGPS policy through Newton's differentiable episode (:mod:`wgps.refine`), after
    MDGPS's iterations."""

    iterations: Annotated[int, Range(ge=0)] = 0
    """Refinement iterations after ``algorithm.iterations``; 0: none. Each samples every training condition
    with the policy, linearises each sample's steps on the tape and takes one Adam step on the policy's
    fully connected layers."""
    samples_per_condition: Annotated[int, Range(ge=1)] = 3
    """Samples per condition and iteration, drawn with the policy's noise."""
    window: Annotated[int, Range(ge=1)] = 32
    """Steps per truncated window: the gradient flows back through at most this many steps."""
    lr: Annotated[float, Range(gt=0)] = 1e-4
    """Adam learning rate of the refinement."""
    clip: Annotated[float, Range(gt=0)] = 1.0
    """Largest norm of a sample's gradient (each clipped to it before they are averaged)."""
    trust: Annotated[float, Range(ge=0)] = 1.0
    """Weight [1/(N m)^2] of the action penalty |u - u_mdgps|^2 against the policy as MDGPS left it, per step."""
    final_steps: Annotated[int, Range(ge=1)] = 100
    """The loss is the study's cost over the episode's last ``final_steps`` steps (per step, without the grasp
    term) plus the action penalty over all steps."""


@dataclass
class VisionConfig:
    """Vision pre-training: the rendered dataset and the network whose conv layers start the policy."""

    images: Annotated[int, Range(ge=2)] = 3000
    """Images in the dataset (its objects at random placements, arm at random or reaching)."""
    objects: list[str] = field(default_factory=lambda: ["cylinder", "cube", "sphere", "parts-primitives"])
    """Objects of the dataset, the images split evenly (catalogue names, mesh paths, part sets; other sets:
    results/vision_shapes)."""
    random_colours: Annotated[float, Range(ge=0, le=1)] = 0.0
    """Share of the images whose object is in a random colour (as algorithm.random_colours draws them), from a
    stream of its own: the placements and arm poses stay those of the same set in own colours. 0: every
    object in its own colour."""
    epochs: Annotated[int, Range(ge=1)] = 40
    """Training epochs (other counts: results/vision_mask)."""
    batch_size: Annotated[int, Range(ge=1)] = 32
    """Images per Adam step."""
    lr: Annotated[float, Range(gt=0)] = 2e-3
    """Adam's initial learning rate (decayed to 0 on a cosine over the epochs)."""
    mask_unseen: bool = False
    """Label points outside the camera's image (mostly the gripper's, high above the object) add nothing to the
    loss or the held-out errors: the net cannot see them, and the policy knows its arm from q. On in
    mdgps_primitives.toml (its effect depends on the training set: results/vision_mask)."""
    finger_swap: bool = False
    """The loss takes each label triple's two finger points in whichever order fits the prediction better: a
    parallel gripper turned half a turn is the same grasp, and a box's posture swaps them at a yaw the image
    cannot tell."""
    precision: Literal["auto", "bf16", "fp32"] = "fp32"
    """Number format of the conv layers while training: "fp32", "bf16", or "auto" (bf16 where the CPU has it
    natively, faster there; its nets place the grasp centres less precisely, so fp32 is the default)."""
    conv1_init: str = ""
    """File with first-layer weights [32, 3, 7, 7] (e.g. cut from an ImageNet net); empty: random."""
    dir: str = "runs/vision"
    """Where the dataset and the trained net are kept and reused (keyed by the settings that make them)."""


@dataclass
class WorldConfig:
    """The whole configuration; the world reads seed, scene, sim, gripper, grasp and camera."""

    seed: Annotated[int, Range(ge=0, le=2**63 - 1)] = 0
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
    refine: RefineConfig = field(default_factory=RefineConfig)

    def validate(self) -> WorldConfig:
        """Check every value against its type and its field's :class:`Range` (every float finite), then the
        rules that tie fields together; the first problem raises :class:`ConfigError`, one line naming the
        key, the value, the rule and the fix. Returns ``self``; :func:`load_config` calls it."""
        conditions = self.scene.conditions
        if not isinstance(conditions, list) or not conditions:
            raise _bad("scene.conditions", conditions, "must be a list of one or more [dx, dy, yaw] entries")
        for i, c in enumerate(conditions):
            if not (isinstance(c, list) and len(c) == 3 and all(_is_number(v) and _finite(v) for v in c)):
                raise _bad(
                    "scene.conditions", conditions, f"entry {i} = {_show(c)} must be three finite numbers [dx, dy, yaw]"
                )
        _check_fields(self, "")
        s, t, cam = self.sim, self.trajopt, self.camera
        if not math.isfinite(s.control_dt):  # a subnormal rate passes "> 0", but 1 / control_hz overflows
            raise _bad(
                "sim.control_hz", s.control_hz, "must be a number > 0 whose control step 1 / control_hz is finite"
            )
        if not (isinstance(s.device, str) and re.fullmatch(r"cpu|cuda(:\d+)?", s.device)):
            raise _bad("sim.device", s.device, "must be 'cpu', 'cuda' or 'cuda:N'")
        _ordered("trajopt.min_step_mult", t.min_step_mult, "trajopt.max_step_mult", t.max_step_mult)
        _ordered("trajopt.min_eta", t.min_eta, "trajopt.max_eta", t.max_eta)
        g = self.grasp
        mujoco_dt = s.control_dt / g.mujoco_substeps
        if g.solver == "mujoco" and g.mujoco_timeconst < 2 * mujoco_dt:
            # The substep is sim.control_hz's too: the message names it, which may be the key the user set.
            raise ConfigError(
                f"config keys 'grasp.mujoco_timeconst' = {g.mujoco_timeconst} and 'grasp.mujoco_substeps' = "
                f"{g.mujoco_substeps}: the contact time constant must be at least two substeps "
                f"({_seconds(2 * mujoco_dt)} s) of the control step of 'sim.control_hz' = {_show(s.control_hz)} "
                f"({_fix('grasp.mujoco_timeconst', 'grasp.mujoco_substeps', 'sim.control_hz')})"
            )
        a = self.algorithm
        if a.placements == "random" and not (a.mode == "mdgps" and a.sample_on == "policy"):
            raise ConfigError(
                f"config key 'algorithm.placements' = 'random' needs algorithm.mode = 'mdgps' and "
                f"algorithm.sample_on = 'policy' (got {a.mode!r}, {a.sample_on!r}): a placement drawn afresh has no "
                f"controller of its own to sample from "
                f"({_fix('algorithm.placements', 'algorithm.mode', 'algorithm.sample_on')})"
            )
        if self.refine.iterations > 0 and a.mode != "mdgps":
            raise ConfigError(
                f"config key 'refine.iterations' = {self.refine.iterations} needs algorithm.mode = 'mdgps' (got "
                f"{a.mode!r}): the refinement trains a policy ({_fix('refine.iterations', 'algorithm.mode')})"
            )
        if self.algorithm.mode == "mdgps" and not cam.width == cam.height >= MIN_POLICY_IMAGE:
            raise ConfigError(
                f"config keys 'camera.width' = {cam.width} and 'camera.height' = {cam.height}: algorithm.mode "
                f"'mdgps' needs a square image of at least {MIN_POLICY_IMAGE} px (the policy's conv layers) "
                f"({_fix('camera.width', 'camera.height')})"
            )
        return self


#: Smallest square image the policy's conv layers (7x7 stride 2, 5x5 stride 2, 5x5) reduce to one pixel.
MIN_POLICY_IMAGE = 31
