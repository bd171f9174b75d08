"""The GPS algorithm skeleton (:class:`Algorithm`) and the trajectory-only algorithm (:class:`TrajOptAlgorithm`).

A *condition* is an object and its placement. Per iteration, the iteration's conditions are sampled
(all the conditions of one object are worlds of one Newton model, sampled together), each sample runs
the grasp routine, whose outcome enters the sample cost at the last step, and then per condition:

    dynamics fit -> cost expansion -> step adjustment -> C-step (KL-constrained LQR)

Sampling, the grasp routine, the dynamics fit and the cost expansion of an object's conditions are one
:class:`~wgps.workers.Job`, run on the algorithm's :class:`~wgps.workers.Pool` (in this process, or on
Ray actors); the step adjustment, the C-step and MDGPS's S-step run here, on the learner. A job's noise
comes from its own seed (:meth:`Algorithm.noise_seed`): the numbers do not depend on the worker count.

The subclasses say only what differs: where samples come from (:meth:`Algorithm.acting_controller`),
the C-step's KL reference (:meth:`Algorithm.kl_references`) and what follows the C-step
(:meth:`Algorithm.after_cstep`: MDGPS's S-step).

Which conditions an iteration samples (:meth:`Algorithm.draw_conditions`): every object, or
``algorithm.objects_per_iteration`` of them drawn at random; at ``scene.conditions``, or with
``algorithm.placements = "random"`` at ``conditions_per_object`` placements per object drawn afresh
like the test placements. A condition keeps its slot (its index, dynamics model, step multiplier and
dual variable) when its placement is drawn again; only its step adjustment restarts, since last
iteration's reference was at another placement. That is MDGPS's own licence: the C-step's reference is
the policy's linearisation on the condition's new samples, whichever placement they came from.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wgps.config import PROJECT_ROOT, with_object
from wgps.controller import Controller, LinearGaussianController, StackedController
from wgps.cost import GraspCost
from wgps.errors import WgpsError
from wgps.recording import recording_path
from wgps.rollout import TrialResult, final_eef_distance
from wgps.samples import Samples
from wgps.scene.parts import expand_objects
from wgps.seeds import seed_key, stream
from wgps.trajopt import TrajInfo, TrajOptError, estimate_cost, init_controller, new_step_multiplier, update
from wgps.workers import Job, JobResult, Pool
from wgps.world import DX, World, random_colours, random_conditions


@dataclass
class IterationStats:
    """One iteration's figures (a row of metrics.csv)."""

    iteration: int
    mean_cost: float
    final_eef_distance_m: float
    grasp_success: float
    kl: float
    step_mult: float
    eta: float
    t_sample: float
    t_grasp: float
    t_dynamics: float
    t_trajopt: float
    t_total: float
    samples_used: int
    cstep_kept: int = 0
    """Conditions whose C-step failed (an ill-conditioned LQR) and which kept their controller."""
    t_workers: float = 0.0
    """Wall time of the iteration's jobs [s] (:mod:`wgps.workers`); t_sample, t_grasp and t_dynamics add
    up the jobs' own times, over every worker."""
    grasp_offset_cm: float = float("nan")
    """Mean horizontal distance of the samples' grasp centre from the true object's planned grasp at the
    episode's end [cm] (the trials' ``reach_xy``): where the acting controller or policy closes."""


@dataclass(frozen=True)
class Condition:
    """One initial condition: an object (a catalogue name or a mesh path) and its placement."""

    object: str
    placement: tuple[float, float, float]
    """[dx [m], dy [m], yaw [rad]] from the stage's object placement."""


@dataclass
class ConditionState:
    """What the C-step keeps per condition between iterations."""

    controller: LinearGaussianController
    """The current linear-Gaussian controller."""
    step_mult: float = 1.0
    """GPS's step multiplier of the KL bound."""
    eta: float = 1.0
    """The KL constraint's dual variable (the next search starts there)."""
    prev: tuple[LinearGaussianController, TrajInfo, float] | None = None
    """Last iteration's (KL reference, TrajInfo, mean grasp cost), for the step adjustment."""
    dynamics_state: dict = dataclasses.field(default_factory=dict)
    """What this condition's dynamics model keeps between fits (``Dynamics.state_dict``; the worker
    that fits it next loads it first)."""


@dataclass
class _Object:
    """One object's conditions; a job samples them all in one World (conditions x samples worlds)."""

    index: int
    """Its place in the expanded object list (part of its jobs' noise seeds)."""
    conditions: list[int] = dataclasses.field(default_factory=list)


def adjusted_step_mult(
    prev: tuple | None, ref: LinearGaussianController, info: TrajInfo, grasp: float, step_mult: float, cfg
) -> float:
    """GPS's step adjustment from the last iteration's ``prev = (reference, TrajInfo, mean grasp cost)``.

    ``ref`` is this iteration's KL reference (the controller itself, or under MDGPS the policy's
    linear fit): its cost under the old and the new dynamics gives the predicted and the actual
    improvement over the old reference.
    """
    if prev is None:
        return step_mult
    prev_ref, prev_info, prev_grasp = prev
    previous = estimate_cost(prev_ref, prev_info) + prev_grasp
    predicted = estimate_cost(ref, prev_info) + prev_grasp
    actual = estimate_cost(ref, info) + grasp
    return new_step_multiplier(previous, predicted, actual, step_mult, cfg)


class Algorithm:
    """Conditions, their C-step state and its checkpoint, the per-condition loop and evaluation.

    The conditions are ``algorithm.objects`` (part sets expanded to their parts,
    :func:`~wgps.scene.parts.expand_objects`; empty: ``scene.object``) x ``scene.conditions`` (or x
    ``conditions_per_object`` random placements); :meth:`add_condition` adds one more. Each condition
    gets ``samples_per_condition`` samples, or with ``sample_split = "shared"`` that many split between
    the objects of an iteration (at least 2).
    """

    Stats = IterationStats
    needs_images = False
    """Whether samples carry camera images (the S-step trains on them)."""

    def __init__(self, cfg, rng: np.random.Generator | None = None, progress: bool = False, pool: Pool | None = None):
        self.cfg = cfg
        a = cfg.algorithm
        self.T = cfg.sim.horizon
        self.progress = progress
        objects = expand_objects(a.objects) or [cfg.scene.object]
        self.objects_per_iteration = min(a.objects_per_iteration or len(objects), len(objects))
        if a.sample_split == "per_object":
            self.N = a.samples_per_condition
        else:
            self.N = max(2, math.ceil(a.samples_per_condition / self.objects_per_iteration))
        self.cost = GraspCost(cfg.cost)
        self.conditions: list[Condition] = []
        self.states: list[ConditionState] = []
        self._objects: dict[str, _Object] = {}
        # Random placements are drawn at every iteration's start (draw_conditions); until then the stage's.
        placements = cfg.scene.conditions if a.placements == "fixed" else [[0.0, 0.0, 0.0]] * a.conditions_per_object
        for name in objects:
            for placement in placements:
                self._append(name, placement)
        self.active = list(range(self.M))
        """The conditions of the current iteration (:meth:`draw_conditions`)."""
        self.pool = pool or Pool(cfg)
        """Where the jobs run (:mod:`wgps.workers`): in this process, or on Ray actors."""
        w0 = World(with_object(cfg, objects[0]), num_worlds=1)
        if self.pool.local is not None:
            self.pool.local.adopt(objects[0], w0)
        inertia = np.diag(w0.mass_matrix()[0])
        # Controllers are never changed in place, so every condition may start from one object.
        self._initial_controller = init_controller(self.T, DX, w0.initial_q, inertia, cfg.trajopt)
        self.states = [ConditionState(self._initial_controller) for _ in self.conditions]
        self.rng = rng or stream(cfg.seed, "training", 0)
        """The S-step's stream (the samples' noise comes from per-job seeds, :meth:`noise_seed`)."""
        # Believed-pose errors come from their own stream, so switching them on leaves every other draw as it was.
        self.pose_rng = stream(cfg.seed, "training", 1)
        self.condition_rng = stream(cfg.seed, "training", 2)
        self.colour_rng = stream(cfg.seed, "training", 4)
        self.samples_used = 0
        self._timings: dict[str, float] = {}

    # -- conditions ------------------------------------------------------------------------------

    @property
    def M(self) -> int:
        """The number of conditions."""
        return len(self.conditions)

    def _append(self, name: str, placement) -> int:
        obj = self._objects.get(name)
        if obj is None:
            obj = self._objects[name] = _Object(len(self._objects))
        m = len(self.conditions)
        self.conditions.append(Condition(name, tuple(float(v) for v in placement)))
        obj.conditions.append(m)
        return m

    def add_condition(self, name: str, placement) -> int:
        """Add a condition (object ``name`` at ``placement = [dx, dy, yaw]``) from the initial controller; its index."""
        m = self._append(name, placement)
        self.states.append(ConditionState(self._initial_controller))
        return m

    def draw_conditions(self) -> list[int]:
        """Choose this iteration's conditions (:attr:`active`): the conditions of every object, or of
        ``objects_per_iteration`` drawn at random; with ``placements = "random"``, their placements drawn
        afresh (offsets up to ``placement_spread``, any yaw). Draws come from their own stream."""
        a = self.cfg.algorithm
        names = list(self._objects)
        if self.objects_per_iteration < len(names):
            chosen = self.condition_rng.choice(len(names), self.objects_per_iteration, replace=False)
            names = [names[i] for i in sorted(chosen)]
        self.active = [m for name in names for m in self._objects[name].conditions]
        if a.placements == "random":
            drawn = random_conditions(len(self.active), a.placement_spread, self.condition_rng)
            for m, placement in zip(self.active, drawn):
                self.conditions[m] = Condition(self.conditions[m].object, tuple(float(v) for v in placement))
                self.states[m].prev = None
        return self.active

    def active_objects(self) -> list[str]:
        """The objects of the current iteration's conditions, in their order."""
        return list(dict.fromkeys(self.conditions[m].object for m in self.active))

    def placements(self, name: str, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The worlds of object ``name``, ``n`` per condition (default: the samples per condition): their
        placements [W, 3] and condition indices [W]."""
        conds = np.repeat(self._objects[name].conditions, n or self.N)
        return np.array([self.conditions[m].placement for m in conds]), conds

    def final_placements(self, name: str, noisy: bool) -> tuple[np.ndarray, np.ndarray]:
        """The final evaluation's worlds of object ``name``: placements [W, 3] and condition indices [W].

        The training's worlds (at fixed placements, or noisy); noise-free at random placements, as many
        placements as a training iteration samples (conditions x samples), each distinct (not the last
        iteration's, whose noise-free rollouts would repeat each other), drawn within ``placement_spread``
        from a stream of their own (the same for every run of the seed, whatever it trained)."""
        placements, conds = self.placements(name)
        if noisy or self.cfg.algorithm.placements == "fixed":
            return placements, conds
        rng = stream(self.cfg.seed, "training", 5, self._objects[name].index)
        return random_conditions(len(conds), self.cfg.algorithm.placement_spread, rng), conds

    # -- what differs between algorithms -------------------------------------------------------------

    def acting_controller(self, name: str, itr: int | None) -> Controller:
        """What acts in object ``name``'s worlds at iteration ``itr`` (None: the final evaluation)."""
        conds = self._objects[name].conditions
        local = np.repeat(np.arange(len(conds)), self.N)
        return StackedController([self.states[m].controller for m in conds], local)

    def kl_references(self, itr: int, samples: Samples) -> dict[int, LinearGaussianController]:
        """Per condition of the iteration, the controller the C-step stays close to (here: the current one)."""
        return {m: self.states[m].controller for m in self.active}

    def after_cstep(self, itr: int, samples: Samples) -> dict:
        """Work after the C-step (MDGPS: the S-step); the iteration's extra figures."""
        return {}

    # -- one iteration -------------------------------------------------------------------------------

    @contextlib.contextmanager
    def timed(self, phase: str):
        """Add the wall time of the block to this iteration's ``phase`` (a ``t_*`` column)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._add_time(phase, time.perf_counter() - t0)

    def _add_time(self, phase: str, seconds: float) -> None:
        self._timings[phase] = self._timings.get(phase, 0.0) + seconds

    def pose_errors(self, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Errors of the object pose given to the planner for ``n`` training samples: positions [n, 3] [m]
        uniform in a disc of ``algorithm.pose_error_radius``, yaws [n] [rad] uniform in
        +-``algorithm.pose_error_yaw``; (None, None) when the errors are off or no policy observes them."""
        a = self.cfg.algorithm
        if not self.needs_images or (a.pose_error_radius == 0 and a.pose_error_yaw == 0):
            return None, None
        r = a.pose_error_radius * np.sqrt(self.pose_rng.uniform(0.0, 1.0, n))
        angle = self.pose_rng.uniform(0.0, 2 * np.pi, n)
        yaw = self.pose_rng.uniform(-a.pose_error_yaw, a.pose_error_yaw, n)
        return np.stack([r * np.cos(angle), r * np.sin(angle), np.zeros(n)], axis=1), yaw

    def object_colours(self, n: int) -> np.ndarray | None:
        """[n, 3] the colours the camera sees ``n`` training samples' objects in (NaN rows: their own), a
        random ``algorithm.random_colours`` share of them random; None when that share is 0 or no policy
        looks."""
        share = self.cfg.algorithm.random_colours
        return random_colours(n, share, self.colour_rng) if share > 0 and self.needs_images else None

    def noise_seed(self, name: str, itr: int | None) -> tuple[int, ...]:
        """The seed of the action noise of object ``name``'s job at iteration ``itr`` (None: the final
        evaluation): a function of the run's seed, the iteration and the object alone, so a job gives the
        same samples on any worker."""
        return seed_key(self.cfg.seed, "training", 3, 0 if itr is None else itr + 1, self._objects[name].index)

    def run_jobs(
        self, itr: int | None, noisy: bool = True, recording_dir: Path | None = None, refine=None
    ) -> dict[str, JobResult]:
        """One job per object of the iteration (the final evaluation, ``itr = None``: of every object), run
        on the pool: samples with grasp outcomes and, when training, each condition's dynamics fit and
        cost expansion, or with ``refine`` (a :class:`~wgps.refine.Refinement`) the policy's refinement
        gradients instead (training draws believed-pose errors, :meth:`pose_errors`; the final evaluation
        gives the true pose)."""
        jobs = []
        for name in self._objects if itr is None else self.active_objects():
            if itr is None:
                placements, conds = self.final_placements(name, noisy)
            else:
                placements, conds = self.placements(name, refine and self.cfg.refine.samples_per_condition)
            pose_error, yaw_error = (None, None) if itr is None else self.pose_errors(len(conds))
            train = itr is not None and refine is None
            fit = {m: self.states[m].dynamics_state for m in self._objects[name].conditions} if train else {}
            jobs.append(
                Job(
                    name,
                    placements,
                    conds,
                    self.acting_controller(name, itr),
                    self.noise_seed(name, itr),
                    noisy=noisy,
                    pose_error=pose_error,
                    yaw_error=yaw_error,
                    colours=None if itr is None else self.object_colours(len(conds)),
                    render=self.needs_images and itr is not None,
                    recording=None if recording_dir is None else recording_path(recording_dir, name),
                    progress=self.progress and itr is not None,
                    fit=fit,
                    initial_state_var=self.cfg.algorithm.initial_state_var,
                    refine=refine,
                    label=f"{'the final evaluation' if itr is None else f'iteration {itr}'}, {name}",
                )
            )
        t0 = time.perf_counter()
        results = self.pool.run(jobs)
        self._add_time("t_workers", time.perf_counter() - t0)
        for r in results:
            self._add_time("t_sample", r.trials.t_rollout)
            self._add_time("t_grasp", r.trials.t_grasp)
            self._add_time("t_dynamics", r.t_dynamics)
        return {job.name: r for job, r in zip(jobs, results)}

    def draw_samples(
        self, itr: int | None, noisy: bool = True, recording_dir: Path | None = None
    ) -> dict[str, TrialResult]:
        """The trials of :meth:`run_jobs`, per object."""
        return {name: r.trials for name, r in self.run_jobs(itr, noisy, recording_dir).items()}

    def iteration(self, itr: int) -> IterationStats:
        t_start = time.perf_counter()
        self._timings = {
            f.name: 0.0 for f in dataclasses.fields(self.Stats) if f.name.startswith("t_") and f.name != "t_total"
        }
        self.draw_conditions()
        results = self.run_jobs(itr)
        samples = Samples.concatenate([r.trials.samples for r in results.values()])
        self.samples_used += samples.N
        infos, costs, grasps = {}, [], {}
        for r in results.values():
            for m, (info, cost, grasp) in r.infos.items():
                infos[m], grasps[m] = info, grasp
                costs.append(cost)
                self.states[m].dynamics_state = r.dynamics_states[m]
        refs = self.kl_references(itr, samples)
        kls, kept = [], 0
        with self.timed("t_trajopt"):
            for m in self.active:
                state = self.states[m]
                state.step_mult = adjusted_step_mult(
                    state.prev, refs[m], infos[m], grasps[m], state.step_mult, self.cfg.trajopt
                )
                state.prev = (refs[m], infos[m], grasps[m])
                try:
                    state.controller, state.eta, kl, _ = update(
                        infos[m], refs[m], state.step_mult, self.cfg.trajopt, eta=state.eta
                    )
                    kls.append(kl)
                except TrajOptError as exc:
                    # One condition's linearisation can be too ill-conditioned for the LQR (the tape's
                    # contact Jacobians at their limit over many steps): a step of size zero, the KL
                    # reference itself, is always feasible, and the next placement brings new samples.
                    # (Not the controller the condition had: under random placements that one was made
                    # for another placement, and MDGPS's S-step would regress onto its actions.)
                    state.controller = refs[m]
                    kept += 1
                    label = Path(self.conditions[m].object).stem or "the stage's object"
                    print(
                        f"note: condition {m} ({label}) keeps its controller at iteration {itr}: {exc}",
                        file=sys.stderr,
                    )
        extra = self.after_cstep(itr, samples)
        reach = np.concatenate([r.trials.outcome.reach_xy for r in results.values()])
        return self.Stats(
            iteration=itr,
            mean_cost=float(np.mean(np.concatenate(costs))),
            final_eef_distance_m=float(final_eef_distance(samples.x).mean()),
            grasp_success=float(samples.grasp_success.mean()),
            kl=float(np.mean(kls)) if kls else float("nan"),
            cstep_kept=kept,
            step_mult=float(np.mean([self.states[m].step_mult for m in self.active])),
            eta=float(np.exp(np.mean(np.log([self.states[m].eta for m in self.active])))),
            **extra,
            **self._timings,
            t_total=time.perf_counter() - t_start,
            samples_used=self.samples_used,
            grasp_offset_cm=float(100 * reach.mean()),
        )

    # -- evaluation ----------------------------------------------------------------------------------

    def evaluate(self, noisy: bool = False, recording_dir: Path | None = None) -> dict:
        """Rollouts of what acts at the end (:meth:`acting_controller` with ``itr = None``) on every
        object at :meth:`final_placements`: grasp success and final eef distance, overall (the mean over
        objects) and per object. With ``recording_dir``, each object's first rollout is recorded to
        ``<dir>/<object>.usdc``."""
        trials = self.draw_samples(None, noisy=noisy, recording_dir=recording_dir)
        per_object = {name: t.summary() for name, t in trials.items()}
        return {
            "grasp_success": float(np.mean([v["grasp_success"] for v in per_object.values()])),
            "final_eef_distance_m": float(np.mean([v["final_eef_distance_m"] for v in per_object.values()])),
            "rollouts": int(sum(v["rollouts"] for v in per_object.values())),
            "per_object": per_object,
        }

    # -- checkpointing -------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """Everything that changes while training, to resume exactly."""
        return {
            "conditions": [(_portable(c.object), c.placement) for c in self.conditions],
            "K": np.stack([s.controller.K for s in self.states]),
            "k": np.stack([s.controller.k for s in self.states]),
            "pol_covar": np.stack([s.controller.pol_covar for s in self.states]),
            "step_mult": np.array([s.step_mult for s in self.states]),
            "eta": np.array([s.eta for s in self.states]),
            # The step adjustment's last iteration (reference, TrajInfo, grasp cost): about 4 MB a condition
            # at T = 100. Random placements drop it at every draw before it is read, so a resume needs it
            # only at fixed placements.
            "prev": [s.prev if self.cfg.algorithm.placements == "fixed" else None for s in self.states],
            "dynamics": {m: s.dynamics_state for m, s in enumerate(self.states) if s.dynamics_state},
            "samples_used": self.samples_used,
            "rng": self.rng.bit_generator.state,
            "pose_rng": self.pose_rng.bit_generator.state,
            "condition_rng": self.condition_rng.bit_generator.state,
            "colour_rng": self.colour_rng.bit_generator.state,
            "active": list(self.active),
        }

    def load_state_dict(self, state: dict) -> None:
        saved = [Condition(_local(o), tuple(p)) for o, p in state["conditions"]]
        # Random placements are the checkpoint's own: only the objects must match the config's.
        same = (lambda c: c.object) if self.cfg.algorithm.placements == "random" else (lambda c: c)
        for c_saved, c_cfg in zip(saved[: self.M], self.conditions, strict=False):
            if same(c_saved) != same(c_cfg):
                raise WgpsError(
                    f"the checkpoint's conditions differ from the config's ({c_saved} against {c_cfg}): "
                    "it belongs to another run"
                )
        if len(saved) < self.M:
            raise WgpsError("the checkpoint has fewer conditions than the config: it belongs to another run")
        self.conditions[: self.M] = saved[: self.M]
        for c in saved[self.M :]:
            self.add_condition(c.object, c.placement)
        for m, s in enumerate(self.states):
            s.controller = LinearGaussianController(state["K"][m], state["k"][m], state["pol_covar"][m])
            s.step_mult = float(state["step_mult"][m])
            s.eta = float(state["eta"][m])
            s.prev = state["prev"][m]
        for m, d in state["dynamics"].items():
            if isinstance(m, str):  # before workers: a model shared by an object's conditions, which keeps nothing
                continue
            self.states[m].dynamics_state = d
        self.samples_used = state["samples_used"]
        self.rng.bit_generator.state = state["rng"]
        self.pose_rng.bit_generator.state = state["pose_rng"]
        if "condition_rng" in state:  # checkpoints written before conditions were drawn per iteration lack it
            self.condition_rng.bit_generator.state = state["condition_rng"]
            self.active = list(state["active"])
        if "colour_rng" in state:  # checkpoints written before random colours in training lack it
            self.colour_rng.bit_generator.state = state["colour_rng"]


def _portable(obj: str) -> str:
    """An object as a checkpoint keeps it: a path inside the project relative to the project root, so
    the run resumes from another checkout (a git worktree, a moved clone); anything else as given."""
    p = Path(obj)
    if p.is_absolute():
        with contextlib.suppress(ValueError):
            return p.relative_to(PROJECT_ROOT).as_posix()
    return obj


def _local(obj: str) -> str:
    """The inverse of ``_portable`` in this checkout."""
    p = PROJECT_ROOT / obj
    return str(p) if not Path(obj).is_absolute() and p.exists() else obj


class TrajOptAlgorithm(Algorithm):
    """Linear-Gaussian controllers per condition improved by the C-step alone (samples from them, the
    KL bound against the previous controller)."""
