"""Where sampling, the grasp routine and the linearisation run: in this process, or on Ray actors.

The learner (:class:`wgps.algorithm.Algorithm`) cuts each iteration into :class:`Job` s, one per
object: its placements, the controller (or policy) that acts, the believed-pose errors, the seed of
the action noise and the dynamics models' state. A job is data, so any :class:`Worker` runs it and
returns the same numbers: the samples, the grasp outcomes, and per condition what the C-step needs
(:func:`wgps.rollout.condition_info`) with the dynamics models' new state. A worker builds the
World of an object the first time it gets one of its jobs and keeps it.

:class:`Pool` runs a list of jobs: with ``workers = 1`` in this process, one after another (as
before Ray); otherwise on that many Ray actors, a job per actor at a time, on a local Ray it starts
itself (``ray_address = ""``) or on the cluster at ``ray_address`` (``ray start --head`` on one machine,
``ray start --address HEAD:6379`` on the others, each with this project installed).

:meth:`Pool.map` runs a module-level function over items the same way, one item per worker at a time,
giving each result as it ends (``wgps compare-dynamics trajopt``: a whole training per item).

A job is data, so a job whose actor dies (killed, out of memory, its machine gone) is run again: Ray
restarts the actor (its Worlds are rebuilt on its next job) and retries the job on it once, with the
same numbers. A job that fails twice ends the run with one line naming the job and the cause.
"""

from __future__ import annotations

import copy
import math
import os
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from wgps.config import with_object
from wgps.controller import Controller
from wgps.cost import GraspCost
from wgps.dynamics import dynamics_class, make_dynamics
from wgps.errors import WgpsError
from wgps.files import fault_point
from wgps.rollout import TrialResult, condition_info, run_trials
from wgps.seeds import generator
from wgps.world import World

if TYPE_CHECKING:
    from wgps.refine import Gradients, Refinement


@dataclass
class Job:
    """One object's share of an iteration (or of an evaluation)."""

    name: str
    """The object (a catalogue name or a mesh/USD path)."""
    placements: np.ndarray
    """[W, 3] placements [dx [m], dy [m], yaw [rad]], one per world."""
    conditions: np.ndarray
    """[W] the condition index of each world."""
    controller: Controller
    """What acts in the worlds."""
    seed: tuple[int, ...]
    """The action noise's stream (:func:`wgps.seeds.seed_key` words, :func:`wgps.seeds.generator`)."""
    noisy: bool = True
    pose_error: np.ndarray | None = None
    """[W, 3] error [m] of the object position given to the grasp planner."""
    yaw_error: np.ndarray | None = None
    """[W] error [rad] of the object yaw given to the grasp planner."""
    colours: np.ndarray | None = None
    """[W, 3] the colour (sRGB) each world's object is drawn in; a NaN row or None: its own colour."""
    render: bool = False
    recording: Path | None = None
    progress: bool = False
    fit: dict[int, dict] = field(default_factory=dict)
    """Conditions whose dynamics to fit on the job's samples -> their model's state before the fit."""
    initial_state_var: float = 0.0
    refine: Refinement | None = None
    """Return the refinement gradients of the acting policy on the job's samples (:mod:`wgps.refine`)."""
    catch: bool = False
    """Return a :class:`~wgps.errors.WgpsError` as the result's ``error`` instead of raising it."""
    label: str = ""
    """What the job is, for messages ("iteration 3, cylinder"); empty: its object."""


@dataclass
class JobResult:
    trials: TrialResult
    infos: dict
    """Per fitted condition: (TrajInfo, cost per sample [N], mean grasp cost)."""
    dynamics_states: dict[int, dict]
    """Per fitted condition: its model's state after the fit."""
    t_dynamics: float
    """Wall time of the fits and cost expansions [s]."""
    error: WgpsError | None = None
    """What ended a job with ``catch`` (then ``trials`` is None)."""
    gradients: Gradients | None = None
    """A ``refine`` job's gradients (their wall time is in ``t_dynamics``)."""


class Worker:
    """Runs jobs of any object of ``cfg`` (a WorldConfig; ``scene.object`` is replaced per job)."""

    def __init__(self, cfg, torch_threads: int | None = None, stdout_to_stderr: bool = False):
        if stdout_to_stderr:  # an actor's prints (Warp's banner, notes) reach the driver's stderr, not its output
            os.dup2(2, 1)
        if torch_threads:
            import torch  # deferred: torch loads in a worker only to set an actor's threads

            torch.set_num_threads(torch_threads)
        self.cfg = cfg
        self.cost = GraspCost(cfg.cost)
        self._worlds: dict = {}
        self._dynamics: dict = {}
        self._linearizers: dict = {}

    def adopt(self, name: str, world) -> None:
        """Keep ``world`` (a World of object ``name``) to replicate from, instead of building one."""
        self._worlds[name] = world

    def world(self, name: str, num_worlds: int):
        """The World of object ``name`` with ``num_worlds`` worlds (built once, replicated to other sizes)."""
        w = self._worlds.get(name)
        if w is None:
            w = World(with_object(self.cfg, name), num_worlds=num_worlds)
        elif w.num_worlds != num_worlds:
            w = w.replica(num_worlds)
        self._worlds[name] = w
        return w

    def dynamics(self, name: str, m: int, state: dict):
        """Condition ``m``'s dynamics model in ``state`` (empty: as built); one per object where the kind
        keeps nothing between fits."""
        shared = dynamics_class(self.cfg.dynamics.kind).shared
        key = name if shared else (name, m)
        if key not in self._dynamics or not (shared or state):
            self._dynamics[key] = make_dynamics(with_object(self.cfg, name), self._worlds[name], self.cfg.sim.horizon)
        if state:
            self._dynamics[key].load_state_dict(state)
        return self._dynamics[key]

    def run(self, job: Job) -> JobResult:
        if not job.catch:
            return self._run(job)
        try:
            return self._run(job)
        except WgpsError as exc:
            return JobResult(None, {}, {}, 0.0, error=exc)

    def call(self, fn, item):
        """``fn(item)`` here (:meth:`Pool.map`): ``fn`` a module-level function, ``item`` data."""
        fault_point("job")
        return fn(item)

    def _run(self, job: Job) -> JobResult:
        fault_point("job")
        world = self.world(job.name, len(job.placements))
        world.set_object_colours(job.colours)
        trials = run_trials(
            world,
            job.controller,
            job.placements,
            generator(job.seed),
            noisy=job.noisy,
            pose_error=job.pose_error,
            yaw_error=job.yaw_error,
            condition_index=job.conditions,
            recording=job.recording,
            render=job.render,
            progress=job.progress,
        )
        t0 = time.perf_counter()
        infos, states = {}, {}
        for m, state in job.fit.items():
            model = self.dynamics(job.name, m, state)
            infos[m] = condition_info(
                trials.samples.take(trials.samples.condition == m), model, self.cost, job.initial_state_var
            )
            states[m] = model.state_dict()
        gradients = None if job.refine is None else self._gradients(job, trials.samples)
        return JobResult(trials, infos, states, time.perf_counter() - t0, gradients=gradients)

    def _gradients(self, job: Job, samples) -> Gradients:
        """The refinement gradients of ``job``'s policy on its samples, the step linearised on the tape."""
        from wgps.dynamics.analytic import StepLinearizer  # deferred: torch loads only for a refinement
        from wgps.refine import policy_gradients, step_jacobians  # deferred: as above

        lin = self._linearizers.get(job.name)
        if lin is None or lin.P != samples.T - 1:
            lin = self._linearizers[job.name] = StepLinearizer(self._worlds[job.name], samples.T - 1, "tape")
        net = job.controller.net
        reference = copy.deepcopy(net)
        reference.load_state_dict(job.refine.reference)
        return policy_gradients(net, reference, samples, step_jacobians(lin, samples), self.cost, job.refine)


def _death(exc: Exception) -> str:
    """Why a Ray worker's job ended, in words, from the kind of Ray's error (its message runs to lines)."""
    import ray  # deferred: as in Pool._start

    e = ray.exceptions
    for kind, words in (
        (e.OutOfMemoryError, "out of memory"),
        (e.NodeDiedError, "its machine left the cluster"),
        (e.ActorUnavailableError, "its process stopped answering"),
        (e.ActorDiedError, "its process died"),
        (e.WorkerCrashedError, "its process crashed"),
    ):
        if isinstance(exc, kind):
            return words
    return type(exc).__name__


def _get(ref, label: str):
    """The result of a Ray task: a :class:`WgpsError` raised on the worker as itself, a worker that died
    twice as one line naming ``label``."""
    import ray  # deferred: as in Pool._start

    died = (
        ray.exceptions.RayActorError,
        ray.exceptions.WorkerCrashedError,
        ray.exceptions.NodeDiedError,
        ray.exceptions.OutOfMemoryError,
    )
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, WgpsError):  # a user's mistake found on a worker: its one-line message
            raise cause from None
        raise
    except died as exc:
        raise WgpsError(
            f"the job of {label} failed twice on Ray workers (the last time: "
            f"{_death(exc)}; Ray's log above has more): the run stops here, what it saved is kept"
        ) from None


class Pool:
    """Runs jobs on ``workers`` workers: this process alone (1), or Ray actors (see the module docstring)."""

    def __init__(self, cfg, workers: int = 1, ray_address: str = "", log_to_driver: bool = True):
        """``log_to_driver``: the actors' output (prefixed by Ray) reaches this process's console; off, it
        stays in Ray's log files (the commands keep it off without ``--verbose``)."""
        if workers < 1:
            raise WgpsError(f"--workers must be at least 1, got {workers}")
        self.workers = workers
        self._home: dict[str, int] = {}
        self.local: Worker | None = None
        """The in-process worker (``workers = 1``), else None."""
        self._actors = []
        if workers == 1 and not ray_address:
            self.local = Worker(cfg)
            return
        self._cfg, self._address, self._log_to_driver = cfg, ray_address, log_to_driver

    def _start(self) -> None:
        """Start (or join) Ray and the actors: on the first jobs, so that a mistake the learner finds
        first (a config, a mesh) ends the run before Ray starts."""
        try:
            import ray  # deferred: Ray (1 s) loads only for more than one worker
        except ImportError:
            raise WgpsError("--workers > 1 and --ray-address need Ray: pip install 'ray>=2.60'") from None
        if not ray.is_initialized():
            # ray.init sets its own SIGTERM handler (sys.exit); the command's (wgps.cli) is put back, so a
            # stopped run ends with its one line and status, close() having run as for any exit.
            on_term = signal.getsignal(signal.SIGTERM)
            try:
                if self._address:
                    ray.init(address=self._address, logging_level="warning", log_to_driver=self._log_to_driver)
                else:
                    ray.init(
                        num_cpus=self.workers,
                        include_dashboard=False,
                        logging_level="warning",
                        log_to_driver=self._log_to_driver,
                    )
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"the Ray cluster at {self._address}" if self._address else "a local Ray"
                raise WgpsError(f"could not start or join {where}: {exc}") from None
            if callable(on_term) and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, on_term)
        # A dead actor is restarted and its job retried once (module docstring); its World is rebuilt on
        # the next job, and the job's numbers do not depend on the process that runs it.
        actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=1)(Worker)
        # A core per actor: the policy's forward pass gives the same numbers on any thread count, and
        # two actors with the learner's threads each would contend for the same cores.
        self._actors = [actor.remote(self._cfg, torch_threads=1, stdout_to_stderr=True) for _ in range(self.workers)]

    def _assign(self, jobs: list[Job]) -> list[int]:
        """An actor per job: the one that first ran its object (its World is built there) while it has
        fewer than its share of the jobs, else the least loaded."""
        n = len(self._actors)
        share, load, out = math.ceil(len(jobs) / n), [0] * n, []
        for job in jobs:
            home = self._home.setdefault(job.name, len(self._home) % n)
            a = home if load[home] < share else min(range(n), key=load.__getitem__)
            load[a] += 1
            out.append(a)
        return out

    def run(self, jobs: list[Job]) -> list[JobResult]:
        """The jobs' results, in their order."""
        if self.local is not None:
            return [self.local.run(job) for job in jobs]
        if not self._actors:
            self._start()

        refs = []
        for job, a in zip(jobs, self._assign(jobs)):
            job.progress = False  # bars from several processes would interleave
            refs.append(self._actors[a].run.remote(job))
        return [_get(ref, job.label or job.name) for job, ref in zip(jobs, refs)]

    def map(self, fn, items: list, labels: list[str]) -> Iterator[tuple[int, object]]:
        """``fn(item)`` for each of ``items`` (``fn`` a module-level function, each item data), one item per
        worker at a time: yields ``(index, result)`` as each one ends (in this process, in their order), so
        the caller keeps each result at once. An item whose worker dies is run again as a job is; one that
        fails twice ends the run with one line naming its label."""
        if self.local is not None:
            for i, item in enumerate(items):
                yield i, self.local.call(fn, item)
            return
        if not self._actors:
            self._start()
        import ray  # deferred: as in _start

        queue, free, pending = list(enumerate(items)), list(range(len(self._actors))), {}
        while queue or pending:
            while queue and free:
                (i, item), a = queue.pop(0), free.pop(0)
                pending[self._actors[a].call.remote(fn, item)] = (i, a)
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            i, a = pending.pop(ref)
            free.append(a)
            yield i, _get(ref, labels[i])

    def close(self) -> None:
        """Stop the actors and leave Ray (a local Ray this process started ends with it)."""
        if self._actors:
            import ray  # deferred: as in _start

            for a in self._actors:
                ray.kill(a)
            self._actors = []
            ray.shutdown()
