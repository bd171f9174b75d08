"""One grasp approach linearised three ways: Newton's tape, batched finite differences, and MuJoCo's.

    wgps compare-dynamics linearisation [--config configs/world.toml] [--press 0.04] [--json] [--smoke]
                                        [--out runs/compare_dynamics/linearisation] [--section.key VALUE ...]

One episode of ``sim.horizon`` steps of a noisy joint-space PD controller towards the grasping posture
of condition 0 (the arm swings over, then closes in on the object, the fingers open), linearised at
every control step:

- **tape**: Newton's differentiable step (Featherstone on ``wp.Tape``), every step a world of one model
  (:class:`~wgps.dynamics.analytic.StepLinearizer`), as ``dynamics.kind = "analytic"`` does;
- **fd**: the same step by one-sided finite differences (eps 1e-3), 22 worlds per step, in one model;
- **mujoco**: MuJoCo's ``mjd_transitionFD`` (forward, eps 1e-6) of each substep of the same scene as
  Newton converts it (``SolverMuJoCo``, the arm torque-driven), chained over the control step, one step
  after another on the CPU. MuJoCo's is another simulator of the scene (soft contacts): its Jacobians are
  compared with its own reference, and they leave out the gravity compensation's dependence on q.

Time per episode of each, and the error of each step's Jacobian, max |J - J_ref| / max |J_ref| over the
arm's (q, qdot) rows and (q, qdot, u) columns, against central differences of the same simulator (Newton:
eps 3e-3, on the steps clear of joint limits; MuJoCo: eps 1e-6), per part of the episode: contact (a
robot body within 2 mm of the object or the table, past the shapes' margins), approach (the
gripper points within 10 cm of their grasp targets, no contact), free motion (the rest). The PD target
is the grasping posture lowered by ``--press`` [m], so that the open fingers meet the object and the table
in the episode's last steps. Writes ``linearisation.md``, ``.csv`` (per step) and ``.png``; ``--json``
prints the figures. ``--smoke``: 12 steps, every figure checked finite.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from wgps.config import WorldConfig, load_config
from wgps.files import atomic_output, atomic_write, writable_folder

SHARED = {"config": "configs/world.toml", "out": Path("runs/compare_dynamics/linearisation"), "smoke": False}
OVERRIDES = True

METHODS = ("tape", "fd", "mujoco")
#: The rows of the table: the methods, then each reference against itself at a finer step.
ROWS = (*METHODS, "newton reference", "mujoco reference")
#: The parts of the episode: the robot touching anything (contact), else the gripper within APPROACH of
#: its grasp (approach), else free motion.
PHASES = ("free motion", "approach", "contact")
APPROACH = 0.10
"""[m] The gripper points' mean distance from their grasp targets below which a step is the approach."""
CONTACT = 0.002
"""[m] A robot body's clearance from the object or the table (past the margins) below which a step is in
contact: the references' perturbations (3e-3 in q) move the fingers by about as much."""
NEWTON_REF_EPS = 3e-3
MUJOCO_EPS, MUJOCO_REF_EPS = 1e-6, 1e-6


def add_arguments(p) -> None:
    p.add_argument("--press", type=float, default=0.04, help="how far below the grasp the PD target lies [m]")
    p.add_argument("--json", action="store_true")


def robot_clearance(world) -> tuple[float, int]:
    """(clearance [m], pressing): the smallest signed distance between a robot body (any body but the
    object) and anything, past the shapes' margins, among world 0's contacts at its current state (inf
    with none), and how many of them press (a negative distance: Newton's contact force acts there,
    ``eval_body_contact``)."""
    # deferred: as in run
    from wgps.transforms import matrix_from_quat

    c = world.collide(world.state_0)
    count = int(c.rigid_contact_count.numpy()[0])
    shape_body = world.model.shape_body.numpy()
    body_q = world.state_0.body_q.numpy()
    s0, s1 = c.rigid_contact_shape0.numpy()[:count], c.rigid_contact_shape1.numpy()[:count]
    p0, p1 = c.rigid_contact_point0.numpy()[:count], c.rigid_contact_point1.numpy()[:count]
    m0, m1 = c.rigid_contact_margin0.numpy()[:count], c.rigid_contact_margin1.numpy()[:count]
    normal = -c.rigid_contact_normal.numpy()[:count]
    obj, clearance, pressing = int(world.object_body[0]), math.inf, 0
    for i in range(count):
        bodies = [int(shape_body[s]) if s >= 0 else -1 for s in (s0[i], s1[i])]
        if not any(b >= 0 and b != obj for b in bodies):
            continue  # the object on the table: no robot body
        points = []
        for b, pt in zip(bodies, (p0[i], p1[i])):
            pose = body_q[b] if b >= 0 else np.array([0, 0, 0, 0, 0, 0, 1.0])
            points.append(matrix_from_quat(pose[3:]) @ pt + pose[:3])
        a, b = points[0] - m0[i] * normal[i], points[1] + m1[i] * normal[i]
        d = float(normal[i] @ (a - b))
        clearance, pressing = min(clearance, d), pressing + (d < 0.0)
    return clearance, pressing


def step_errors(J: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """[K] per step max |J - ref| / max |ref| of J, ref: [K, 14, 21] (arm rows; q, qdot, u columns)."""
    return np.abs(J - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))


def newton_jacobians(world, x: np.ndarray, u: np.ndarray, cond: np.ndarray) -> dict:
    """Per method, (seconds, [T-1, 14, 21]) of the arm rows, plus the central reference."""
    # deferred: the simulator (Warp) loads only when the command runs, not for --help
    from wgps.dynamics.analytic import StepLinearizer

    cols = np.r_[0:14, 32:39]
    out = {}
    for name, lin in (
        ("tape", StepLinearizer(world, len(u), "tape")),
        ("fd", StepLinearizer(world, len(u), "fd", fd_eps=1e-3)),
    ):
        lin.linearize(x, u, cond)  # loads the kernels (and captures the tape's backward pass)
        t0 = time.perf_counter()
        F = lin.linearize(x, u, cond)[1]
        out[name] = (time.perf_counter() - t0, F[:, :14][:, :, cols])
    for name, eps in (("reference", NEWTON_REF_EPS), ("reference, finer", NEWTON_REF_EPS / 3)):
        _, Jp = StepLinearizer(world, len(u), "fd", fd_eps=eps).linearize(x, u, cond)
        _, Jn = StepLinearizer(world, len(u), "fd", fd_eps=-eps).linearize(x, u, cond)
        out[name] = (math.nan, (0.5 * (Jp + Jn))[:, :14][:, :, cols])
    return out


def mujoco_jacobians(cfg, world, states: list, u: np.ndarray) -> dict:
    """Per method (mujoco and its reference), (seconds, [T-1, 14, 21]): each control step from the Newton
    state it starts at, in MuJoCo's conversion of the World's model."""
    # deferred: MuJoCo and Newton's converter load only when the command runs
    from wgps.grasp.mujoco_routine import MujocoGraspRoutine

    routine = MujocoGraspRoutine(world, cfg.sim.substeps, cfg.grasp.mujoco_timeconst)
    routine.torque_drives(cfg.gripper.finger_kp, cfg.gripper.finger_kd)
    out = {}
    for name, eps, centered in (
        ("mujoco", MUJOCO_EPS, False),
        ("mujoco reference", MUJOCO_REF_EPS, True),
        ("mujoco reference, finer", MUJOCO_REF_EPS / 10, True),
    ):
        J, seconds = np.zeros((len(u), 14, 21)), 0.0
        for t in range(len(u)):
            q, qd = states[t]
            world.state_0.joint_q.assign(q)
            world.state_0.joint_qd.assign(qd)
            routine.load(world)
            t0 = time.perf_counter()
            A, B = routine.step_jacobians(0, u[t], eps, centered)
            seconds += time.perf_counter() - t0
            J[t] = np.concatenate([A, B], axis=1)
        out[name] = (seconds, J)
    return out


def run(args) -> int:
    # deferred: the simulator (Warp) loads only when the command runs, not for --help
    from wgps.dynamics_comparison import pd_samples
    from wgps.scene.feasibility import check_task
    from wgps.world import World

    cfg = load_config(WorldConfig, args.config, args.overrides)
    writable_folder(args.out, "--out")  # before the episode
    check_task(cfg)
    T = 12 if args.smoke else cfg.sim.horizon
    samples, _, _ = pd_samples(cfg, 1, T, cfg.seed, lower=args.press)
    u = samples.u[0, :-1]
    cond = np.asarray(cfg.scene.conditions[0], dtype=float)
    # The episode again in one world, its whole joint state kept at every step (the object's and the
    # fingers' too, which MuJoCo starts each step from).
    world = World(cfg, num_worlds=1)
    world.reset(cond[None])
    states, xs, contacts = [], [world.state()[0]], []
    for t in range(T - 1):
        states.append((world.state_0.joint_q.numpy().copy(), world.state_0.joint_qd.numpy().copy()))
        contacts.append(robot_clearance(world))
        xs.append(world.step(u[t : t + 1])[0])
    x = np.array(xs)
    gap = np.linalg.norm(x[:, 14:23].reshape(T, 3, 3), axis=-1).mean(axis=-1)[:-1]  # [T-1] at each step's start
    jac = newton_jacobians(world, x[:-1], u, cond)
    world.reset(cond[None])
    jac.update(mujoco_jacobians(cfg, world, states, u))

    lim = world.joint_limits
    clear = np.minimum(x[:-1, :7] - lim[:, 0], lim[:, 1] - x[:-1, :7]).min(axis=1) > 0.05
    errors = {
        "tape": step_errors(jac["tape"][1], jac["reference"][1]),
        "fd": step_errors(jac["fd"][1], jac["reference"][1]),
        "mujoco": step_errors(jac["mujoco"][1], jac["mujoco reference"][1]),
        # How well defined the references are: each against itself at a finer step.
        "newton reference": step_errors(jac["reference, finer"][1], jac["reference"][1]),
        "mujoco reference": step_errors(jac["mujoco reference, finer"][1], jac["mujoco reference"][1]),
    }
    clearance, pressing = (np.array(v) for v in zip(*contacts))  # [T-1] each
    phase = np.where(clearance < CONTACT, "contact", np.where(gap < APPROACH, "approach", "free motion"))
    res = {"horizon": T, "substeps": cfg.sim.substeps, "steps_near_joint_limits": int((~clear).sum())}
    for m in ROWS:
        if m in METHODS:
            res[f"{m}_s_per_episode"] = jac[m][0]
        for name in PHASES:
            # Newton's central reference is no reference within ~0.05 rad of a joint limit (stiff penalty).
            sel = (phase == name) & (True if m.startswith("mujoco") else clear)
            res[f"{m}_error_{name.replace(' ', '_')}"] = (
                {
                    "steps": int(sel.sum()),
                    "median": float(np.median(errors[m][sel])),
                    "max": float(errors[m][sel].max()),
                }
                if sel.any()
                else {"steps": 0, "median": math.nan, "max": math.nan}
            )
    res["tape_over_mujoco_time"] = res["tape_s_per_episode"] / res["mujoco_s_per_episode"]

    with atomic_output(args.out / "linearisation.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["step", "gripper_to_grasp_m", "robot_clearance_m", "robot_contacts_pressing", "phase"]
            + ["clear_of_joint_limits"]
            + [f"{m.replace(' ', '_')}_error" for m in ROWS]
        )
        for t in range(T - 1):
            w.writerow(
                [t, f"{gap[t]:.4f}", f"{clearance[t]:.5f}", pressing[t], phase[t], bool(clear[t])]
                + [f"{errors[m][t]:.3e}" for m in ROWS]
            )
    lines = [
        f"One episode of {T} steps ({cfg.sim.substeps} substeps each), linearised at its {T - 1} steps.",
        "",
        "| method | time per episode [s] | " + " | ".join(f"error, {p} (median / max, steps)" for p in PHASES) + " |",
        "|---" * (2 + len(PHASES)) + "|",
    ]
    for m in ROWS:
        cells = []
        for p in PHASES:
            e = res[f"{m}_error_{p.replace(' ', '_')}"]
            cells.append(f"{e['median']:.1e} / {e['max']:.1e} ({e['steps']})" if e["steps"] else "no steps")
        seconds = f"{res[f'{m}_s_per_episode']:.2f}" if m in METHODS else "-"
        lines.append(f"| {m} | {seconds} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"The tape takes {res['tape_over_mujoco_time']:.2f}x MuJoCo's time. Newton's errors leave out "
        f"{res['steps_near_joint_limits']} steps near joint limits.",
    ]
    atomic_write(args.out / "linearisation.md", "\n".join(lines) + "\n")
    _plot(gap, clearance, errors, clear, args.out / "linearisation.png")
    if args.json:
        print(json.dumps(res))
    else:
        print("\n".join(lines))
        print(f"\nwrote {args.out}/linearisation.md, .csv, .png")
    if args.smoke:
        figures = [res[f"{m}_s_per_episode"] for m in METHODS] + [v for e in errors.values() for v in e]
        if not all(math.isfinite(v) for v in figures):
            print("smoke: a figure is not finite", file=sys.stderr)
            return 1
    return 0


def _plot(gap, clearance, errors: dict, clear, path: Path) -> None:
    """The gripper's distance from its grasp with the contact steps marked, and each step's error."""
    import matplotlib  # deferred: matplotlib (1 s with pyplot) loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: as above

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    steps = np.arange(len(gap))
    ax0.plot(steps, 100 * gap, "k-")
    ax0.set_ylabel("gripper to grasp [cm]")
    ax0.axhline(100 * APPROACH, color="grey", ls=":")
    touching = np.flatnonzero(clearance < CONTACT)
    ax0.plot(touching, 100 * gap[touching], "r.", label=f"robot within {1000 * CONTACT:.0f} mm of a contact")
    ax0.legend()
    for m in METHODS:
        e = np.where(clear | (m == "mujoco"), errors[m], np.nan)
        ax1.semilogy(steps, e, ".-", label=m)
    ax1.set_xlabel("control step")
    ax1.set_ylabel("Jacobian error (normalised)")
    ax1.legend()
    for ax in (ax0, ax1):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
