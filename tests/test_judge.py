"""The grasp routine's judgement (:func:`wgps.grasp.routine.judge`) on constructed measurements: each
condition alone decides a trial, at its threshold too, and the reasons come in their order; and
:meth:`GraspRoutine.run` on a scripted stepper gives judge()'s verdict on what it measured. No
simulation: these run in seconds."""

from __future__ import annotations

import numpy as np
import pytest

from wgps.grasp.routine import PUSHED_AWAY, judge

MIN_LIFT, MAX_OFFSET = 0.05, 0.06

#: A trial that is held with margin on every condition [m]; each case below changes what it names.
GOOD = {"lift": 0.10, "offset": 0.01, "closed_offset": 0.01, "pushed": 0.0}

#: (what changes, expected success, expected reason).
CASES = [
    ({}, True, "held"),
    # the end: lifted clear of the table AND the centre near the grasp centre, each alone decides
    ({"lift": 0.01}, False, "slipped"),  # between the fingers at the end, not lifted
    ({"lift": -0.001}, False, "slipped"),
    ({"offset": 0.08}, False, "dropped on return"),  # lifted (the lift alone would say held), out of the hand
    ({"offset": 0.08, "lift": 0.0}, False, "dropped on return"),
    # thresholds are strict: at the threshold is not enough
    ({"lift": MIN_LIFT}, False, "slipped"),
    ({"lift": MIN_LIFT + 1e-9}, True, "held"),
    ({"offset": MAX_OFFSET}, False, "dropped on return"),
    ({"offset": MAX_OFFSET - 1e-9}, True, "held"),
    # not between the fingers when they closed: pushed away if the episode moved it, else missed
    ({"closed_offset": 0.09, "offset": 0.09, "lift": 0.0, "pushed": 0.03}, False, "pushed away"),
    ({"closed_offset": 0.09, "offset": 0.09, "lift": 0.0, "pushed": 0.01}, False, "missed"),
    ({"closed_offset": 0.09, "offset": 0.09, "lift": 0.0, "pushed": PUSHED_AWAY}, False, "missed"),
    ({"closed_offset": 0.09, "offset": 0.09, "lift": 0.0, "pushed": PUSHED_AWAY + 1e-9}, False, "pushed away"),
    ({"closed_offset": MAX_OFFSET, "offset": 0.09, "lift": 0.0}, False, "missed"),  # strict: at it is out
    ({"closed_offset": MAX_OFFSET - 1e-9, "offset": 0.09, "lift": 0.0}, False, "dropped on return"),
    # out of the hand at closing but near the grasp centre at the end, not lifted: missed, not slipped
    ({"closed_offset": 0.09, "lift": 0.0}, False, "missed"),
    ({"closed_offset": 0.09, "lift": 0.0, "pushed": 0.03}, False, "pushed away"),
    # in the hand at closing: slipped or dropped, however far the episode pushed it
    ({"lift": 0.0, "pushed": 0.05}, False, "slipped"),
    ({"offset": 0.08, "pushed": 0.05}, False, "dropped on return"),
    # the end decides success: a held object counts as held however it got there (today's judgement)
    ({"pushed": 0.062}, True, "held"),
    ({"closed_offset": 0.09}, True, "held"),
    ({"closed_offset": 0.09, "pushed": 0.05}, True, "held"),
]


def _judge(rows: list[dict], min_lift=MIN_LIFT, max_offset=MAX_OFFSET, pushed_away=PUSHED_AWAY):
    arrays = {k: np.array([r[k] for r in rows], dtype=np.float64) for k in GOOD}
    return judge(
        arrays["lift"], arrays["offset"], arrays["closed_offset"], arrays["pushed"], min_lift, max_offset, pushed_away
    )


@pytest.mark.parametrize(("change", "success", "reason"), CASES, ids=[str(c[0]) or "good" for c in CASES])
def test_each_condition_decides_a_trial(change, success, reason):
    got_success, got_reason = _judge([GOOD | change])
    assert (bool(got_success[0]), got_reason[0]) == (success, reason)


def test_the_worlds_are_judged_each_on_its_own():
    """All the cases in one call of W worlds (and reversed): each world gets its own verdict."""
    rows = [GOOD | c for c, _, _ in CASES]
    expected = ([s for _, s, _ in CASES], [r for _, _, r in CASES])
    success, reason = _judge(rows)
    assert success.dtype == bool and success.shape == reason.shape == (len(CASES),)
    assert reason.dtype == object and all(type(r) is str for r in reason)
    assert (success.tolist(), reason.tolist()) == expected
    success, reason = _judge(rows[::-1])
    assert (success.tolist()[::-1], reason.tolist()[::-1]) == expected
    # success and reason agree
    assert all((r == "held") == s for s, r in zip(success, reason))


def test_the_thresholds_are_the_arguments():
    """min_lift, max_offset and pushed_away are read from the arguments, not fixed in the function."""
    trial = [{"lift": 0.04, "offset": 0.03, "closed_offset": 0.03, "pushed": 0.0}]
    assert _judge(trial, min_lift=0.03)[1].tolist() == ["held"]
    assert _judge(trial, min_lift=0.045)[1].tolist() == ["slipped"]
    assert _judge(trial, min_lift=0.03, max_offset=0.02)[1].tolist() == ["missed"]
    assert _judge(trial, min_lift=0.03, max_offset=0.035)[1].tolist() == ["held"]
    away = [{"lift": 0.0, "offset": 0.09, "closed_offset": 0.09, "pushed": 0.03}]
    assert _judge(away)[1].tolist() == ["pushed away"]
    assert _judge(away, pushed_away=0.04)[1].tolist() == ["missed"]
    assert _judge(away, pushed_away=0.025)[1].tolist() == ["pushed away"]
    # the end's offset and the closed offset each use max_offset
    dropped = [{"lift": 0.1, "offset": 0.05, "closed_offset": 0.01, "pushed": 0.0}]
    assert _judge(dropped, max_offset=0.04)[1].tolist() == ["dropped on return"]
    assert _judge(dropped, max_offset=0.055)[1].tolist() == ["held"]
    late = [{"lift": 0.0, "offset": 0.03, "closed_offset": 0.05, "pushed": 0.0}]
    assert _judge(late, max_offset=0.04)[1].tolist() == ["missed"]
    assert _judge(late, max_offset=0.055)[1].tolist() == ["slipped"]


def test_no_world_is_judged_on_nothing():
    success, reason = _judge([])
    assert success.shape == reason.shape == (0,)


# -- the routine's verdict is the judgement of what it measured -------------------------------------------


class _Array:
    def __init__(self, a):
        self.a = a

    def numpy(self):
        return self.a

    def fill_(self, value):
        pass


class _ScriptedStepper:
    """Enough of a :class:`~wgps.world.stepper.Stepper` for :meth:`GraspRoutine.run` on Featherstone, without
    the descent: a still hand, and objects that sit where ``script`` puts them at the episode's end (before
    the routine steps), once the fingers closed and at the end of the return and hold."""

    HAND = np.array([0.0, 0.0, 0.06])

    def __init__(self, cfg, start, script):
        import trimesh

        self.cfg = cfg
        self.script = np.asarray(script, dtype=np.float64)  # [3 phases, W, 3] object positions [m]
        self.num_worlds = W = self.script.shape[1]
        self.object_start = np.asarray(start, dtype=np.float64)
        self.initial_q = np.zeros((W, 7))
        self.state_0 = type("State", (), {"joint_q": _Array(np.zeros(9))})()
        self.model = type("Model", (), {"shape_material_kf": _Array(None)})()
        box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
        box.apply_translation([0.0, 0.0, 0.02])  # the object-file convention: frame at the bottom centre
        self.task = type("Task", (), {"table_top_z": 0.0, "object_mesh": box})()
        pose = np.eye(4)
        pose[:3, 3] = self.HAND
        self.true_grasps = [type("Grasp", (), {"tool_pose": pose})() for _ in range(W)]
        self.recorder = None
        self.steps = 0
        self.finger_force = 0.0

    def hand_poses(self):
        pose = np.eye(4)
        pose[:3, 3] = self.HAND
        return np.broadcast_to(pose, (self.num_worlds, 4, 4)).copy()

    def object_poses(self):
        g = self.cfg.grasp
        phase = 0 if self.steps == 0 else 1 if self.steps <= g.close_steps else 2
        quat = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (self.num_worlds, 4))
        return np.concatenate([self.script[phase], quat], axis=1)

    def joint_state(self):
        return np.zeros((self.num_worlds, 7)), np.zeros((self.num_worlds, 7))

    def set_gains(self, *args):
        pass

    def set_targets(self, targets, fingers):
        pass

    def actuate(self, action):
        pass

    def simulate(self, substeps):
        self.steps += 1

    def check_finite(self, values, what):
        pass

    def episode_gains(self):
        pass


def test_the_routine_judges_what_it_measured():
    """GraspRoutine.run on scripted object positions: its verdict per world is judge()'s, and each world
    is decided by another condition (a routine that judged by the lift alone would call world 1 held)."""
    from wgps.config import WorldConfig, load_config
    from wgps.grasp.routine import GraspRoutine

    overrides = ["grasp.solver=featherstone", "grasp.descend=false", "grasp.close_steps=2"]
    cfg = load_config(WorldConfig, None, [*overrides, "grasp.return_steps=2", "grasp.hold_steps=1"])
    assert (cfg.grasp.min_lift, cfg.grasp.max_offset, PUSHED_AWAY) == (0.05, 0.06, 0.02)
    # The object's centre is 2 cm above its frame; the hand's grasp centre is at z = 6 cm.
    at_hand, far = [0.0, 0.0, 0.04], [0.10, 0.0, 0.0]
    worlds = {  # world: (start, at the episode's end, closed, at the end), expected reason
        "held": ([0, 0, 0.04], at_hand, at_hand, [0.0, 0.0, 0.06]),
        "dropped on return": ([0, 0, 0.04], at_hand, at_hand, [0.08, 0.0, 0.06]),  # lifted 6 cm, 8 cm off
        "slipped": ([0, 0, 0.04], at_hand, at_hand, [0.0, 0.0, 0.01]),  # 3 cm off, lifted 1 cm
        "pushed away": ([0, 0, 0.0], [0.03, 0.0, 0.0], far, far),
        "missed": ([0, 0, 0.0], [0.01, 0.0, 0.0], far, far),
        "held, pushed 3 cm": ([0.03, 0, 0.04], at_hand, at_hand, [0.0, 0.0, 0.06]),
    }
    start = [w[0] for w in worlds.values()]
    script = [[w[k] for w in worlds.values()] for k in (1, 2, 3)]
    out = GraspRoutine(_ScriptedStepper(cfg, start, script)).run()
    expected = [name.split(",")[0] for name in worlds]
    assert out.reason.tolist() == expected, dict(lift=out.lift, offset=out.offset, closed=out.closed_offset)
    assert out.success.tolist() == [r == "held" for r in expected]
    np.testing.assert_allclose(out.lift, [0.06, 0.06, 0.01, 0.0, 0.0, 0.06], atol=1e-12)
    np.testing.assert_allclose(out.pushed, [0.0, 0.0, 0.0, 0.03, 0.01, 0.03], atol=1e-12)
    success, reason = judge(out.lift, out.offset, out.closed_offset, out.pushed, 0.05, 0.06)
    assert success.tolist() == out.success.tolist() and reason.tolist() == out.reason.tolist()
