"""Running a controller on worlds: trials (rollouts from given placements, then the grasp routine and its
judgement) and what the C-step needs from a condition's samples.

Below both :mod:`wgps.workers` (a job is trials, then per condition :func:`condition_info`) and the
commands that evaluate (:mod:`wgps.evaluate`, training's final evaluation through the workers).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wgps.controller import Controller
from wgps.cost import EEF, GraspCost
from wgps.dynamics import Dynamics
from wgps.recording import Recorder
from wgps.samples import Samples
from wgps.sampling import sample
from wgps.trajopt import TrajInfo
from wgps.world import DX, GraspOutcome, World


def final_eef_distance(x: np.ndarray) -> np.ndarray:
    """[N] mean distance of the 3 gripper points from their targets at the last step [m], for x: [N, T, dX]."""
    e = x[:, -1, EEF].reshape(-1, 3, 3)
    return np.linalg.norm(e, axis=-1).mean(axis=-1)


@dataclass
class TrialResult:
    """W trials: their trajectories and the grasp routine's outcome."""

    samples: Samples
    outcome: GraspOutcome
    t_rollout: float = 0.0
    """Wall time of the rollouts [s]."""
    t_grasp: float = 0.0
    """Wall time of the grasp routine [s]."""

    @property
    def success(self) -> np.ndarray:
        """[W] bool grasp success."""
        return self.outcome.success

    def per_trial(self) -> list[dict]:
        """Each trial's outcome and what explains it: the failure reason, the final eef error, the grasp
        centre's offset from the (true) grasp at the episode's end, what the judgement measured (push, lift,
        slip, between the pads) and the object's offset in the hand from the requested posture."""
        o, eef = self.outcome, final_eef_distance(self.samples.x)
        return [
            {
                "success": bool(o.success[w]),
                "reason": str(o.reason[w]),
                "final_eef_cm": round(100 * float(eef[w]), 3),
                "reach_xy_cm": round(100 * float(o.reach_xy[w]), 3),
                "reach_z_cm": round(100 * float(o.reach_z[w]), 3),
                "reach_closing_cm": round(100 * float(o.reach_closing[w]), 3),
                "reach_lateral_cm": round(100 * float(o.reach_lateral[w]), 3),
                "pushed_cm": round(100 * float(o.pushed[w]), 3),
                "lift_cm": round(100 * float(o.lift[w]), 3),
                "slip_mm": round(1000 * float(o.slip[w]), 2),
                "between_pads": bool(o.between_pads[w]),
                "posture_offset_cm": round(100 * float(o.posture_offset[w]), 3),
            }
            for w in range(len(o.success))
        ]

    def summary(self) -> dict:
        """Grasp success rate, mean final eef distance [m] and the number of rollouts."""
        return {
            "grasp_success": float(self.success.mean()),
            "final_eef_distance_m": float(final_eef_distance(self.samples.x).mean()),
            "rollouts": int(self.samples.N),
        }


def run_trials(
    world: World,
    controller: Controller,
    conditions: np.ndarray,
    rng: np.random.Generator,
    noisy: bool = False,
    pose_error: np.ndarray | None = None,
    yaw_error: np.ndarray | None = None,
    condition_index: np.ndarray | None = None,
    recording: Path | None = None,
    render: bool = False,
    progress: bool = False,
) -> TrialResult:
    """One trial of ``controller`` per world of ``world`` from ``conditions [W, 3]``, then the grasp routine.

    Args:
        noisy: act with the controller's noise (else its mean action).
        pose_error: [W, 3] error [m] of the object position given to the grasp planner.
        yaw_error: [W] error [rad] of the object yaw given to the grasp planner.
        condition_index: [W] condition label of each sample (default 0).
        recording: a .usda path: the first world's rollout and grasp are recorded there.
        render: render images even when the controller does not need them (the S-step does).
    """
    W = world.num_worlds
    index = np.zeros(W, dtype=int) if condition_index is None else condition_index
    rec = None
    if recording is not None:
        rec = world.recorder = Recorder(world, recording, visible_worlds=1)
    try:
        t0 = time.perf_counter()
        s = sample(
            world,
            controller,
            conditions,
            index,
            rng,
            noisy=noisy,
            render=render,
            progress=progress,
            object_pose_error=pose_error,
            yaw_error=yaw_error,
        )
        t1 = time.perf_counter()
        outcome = world.grasp()
        t2 = time.perf_counter()
    finally:
        world.recorder = None
        if rec is not None:
            rec.close()
    s.grasp_success = outcome.success
    return TrialResult(s, outcome, t1 - t0, t2 - t1)


def condition_info(
    S: Samples, dynamics: Dynamics, cost: GraspCost, initial_state_var: float
) -> tuple[TrajInfo, np.ndarray, float]:
    """What the C-step needs from one condition's samples: (TrajInfo, cost per sample [N], mean grasp cost)."""
    Cm, cv, cc, l = cost.quadratic(S.x, S.u)
    grasp = cost.grasp_term(S.grasp_success)
    dyn = dynamics.fit(S)
    x0 = S.x[:, 0]
    x0sigma = np.cov(x0.T, bias=True) + initial_state_var * np.eye(DX)
    return TrajInfo(dyn, Cm, cv, cc, x0.mean(axis=0), x0sigma), l.sum(axis=1) + grasp, float(grasp.mean())
