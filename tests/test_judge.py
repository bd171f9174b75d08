"""The grasp routine's judgements (:func:`wgps.grasp.routine.judge_held`, the default, and
:func:`~wgps.grasp.routine.judge_lifted`, the one before it) on constructed measurements: each condition
alone decides a trial, at its threshold too, and the reasons come in their order; the pads' segment test
on known solids; and :meth:`GraspRoutine.run` on a scripted stepper gives the judgement's verdict on what it
measured. No simulation: these run in seconds."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from wgps.grasp.routine import PUSHED_AWAY, judge_held, judge_lifted, segments_cross_hull

MIN_LIFT, MAX_OFFSET = 0.05, 0.06

#: A trial that is held with margin on every condition [m]; each case below changes what it names.
GOOD = {"lift": 0.10, "offset": 0.01, "closed_offset": 0.01, "pushed": 0.0}

#: (what changes, expected success, expected reason) under judge_lifted.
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
    # the end decides success: a held object counts as held however it got there (what "held" changes)
    ({"pushed": 0.062}, True, "held"),
    ({"closed_offset": 0.09}, True, "held"),
    ({"closed_offset": 0.09, "pushed": 0.05}, True, "held"),
]


def _judge(rows: list[dict], min_lift=MIN_LIFT, max_offset=MAX_OFFSET, pushed_away=PUSHED_AWAY):
    arrays = {k: np.array([r[k] for r in rows], dtype=np.float64) for k in GOOD}
    return judge_lifted(
        arrays["lift"], arrays["offset"], arrays["closed_offset"], arrays["pushed"], min_lift, max_offset, pushed_away
    )


@pytest.mark.parametrize(("change", "success", "reason"), CASES, ids=[str(c[0]) or "good" for c in CASES])
def test_lifted_each_condition_decides_a_trial(change, success, reason):
    got_success, got_reason = _judge([GOOD | change])
    assert (bool(got_success[0]), got_reason[0]) == (success, reason)


def test_lifted_worlds_are_judged_each_on_its_own():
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


def test_lifted_thresholds_are_the_arguments():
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
    success, reason = _held([])
    assert success.shape == reason.shape == (0,)


# -- "held": the default judgement ------------------------------------------------------------------------

MAX_SLIP, MAX_PUSH = 0.01, 0.01

#: A trial held with margin on every condition of judge_held [m].
HELD = {"lift": 0.10, "closed_offset": 0.01, "pushed": 0.0, "slip": 0.001, "between": True}

#: (what changes, expected success, expected reason) under judge_held.
HELD_CASES = [
    ({}, True, "held"),
    # each condition alone fails a trial that is otherwise held
    ({"lift": 0.01}, False, "slipped"),
    ({"between": False}, False, "dropped on return"),
    ({"slip": 0.02}, False, "moved in hand"),
    ({"pushed": 0.03}, False, "pushed away"),
    # strict thresholds: at the threshold fails
    ({"lift": MIN_LIFT}, False, "slipped"),
    ({"lift": MIN_LIFT + 1e-9}, True, "held"),
    ({"slip": MAX_SLIP}, False, "moved in hand"),
    ({"slip": MAX_SLIP - 1e-9}, True, "held"),
    ({"pushed": MAX_PUSH}, False, "pushed away"),
    ({"pushed": MAX_PUSH - 1e-9}, True, "held"),
    # a grasp far from the hand once closed is a miss (the closed offset does not decide success alone)
    ({"closed_offset": 0.09, "between": False, "lift": 0.0}, False, "missed"),
    ({"closed_offset": MAX_OFFSET, "between": False}, False, "missed"),
    ({"closed_offset": MAX_OFFSET - 1e-9, "between": False}, False, "dropped on return"),
    ({"closed_offset": 0.09}, True, "held"),
    # the reasons' order: pushed away, missed, dropped on return, slipped, moved in hand
    ({"pushed": 0.03, "closed_offset": 0.09, "between": False, "lift": 0.0, "slip": 0.05}, False, "pushed away"),
    ({"closed_offset": 0.09, "between": False, "lift": 0.0, "slip": 0.05}, False, "missed"),
    ({"between": False, "lift": 0.0, "slip": 0.05}, False, "dropped on return"),
    ({"lift": 0.0, "slip": 0.05}, False, "slipped"),
    # what the old judgement called held: pushed 6.2 cm before the fingers closed; slipped 3 cm in the hand
    ({"pushed": 0.062}, False, "pushed away"),
    ({"slip": 0.03}, False, "moved in hand"),
]


def _held(rows: list[dict], min_lift=MIN_LIFT, max_offset=MAX_OFFSET, max_slip=MAX_SLIP, max_push=MAX_PUSH):
    a = {k: np.array([r[k] for r in rows], dtype=bool if k == "between" else np.float64) for k in HELD}
    return judge_held(
        a["lift"], a["closed_offset"], a["pushed"], a["slip"], a["between"], min_lift, max_offset, max_slip, max_push
    )


@pytest.mark.parametrize(("change", "success", "reason"), HELD_CASES, ids=[str(c[0]) or "good" for c in HELD_CASES])
def test_held_each_condition_decides_a_trial(change, success, reason):
    got_success, got_reason = _held([HELD | change])
    assert (bool(got_success[0]), got_reason[0]) == (success, reason)


def test_held_worlds_are_judged_each_on_its_own():
    rows = [HELD | c for c, _, _ in HELD_CASES]
    expected = ([s for _, s, _ in HELD_CASES], [r for _, _, r in HELD_CASES])
    for order in (1, -1):
        success, reason = _held(rows[::order])
        assert success.dtype == bool and reason.dtype == object and all(type(r) is str for r in reason)
        assert (success.tolist()[::order], reason.tolist()[::order]) == expected


def test_held_thresholds_are_the_arguments():
    """min_lift, max_offset, max_slip and max_push are read from the arguments."""
    trial = [HELD | {"lift": 0.04, "slip": 0.015, "pushed": 0.015, "closed_offset": 0.03}]
    assert _held(trial)[1].tolist() == ["pushed away"]
    assert _held(trial, max_push=0.02)[1].tolist() == ["slipped"]
    assert _held(trial, max_push=0.02, min_lift=0.03)[1].tolist() == ["moved in hand"]
    assert _held(trial, max_push=0.02, min_lift=0.03, max_slip=0.02)[1].tolist() == ["held"]
    away = [HELD | {"closed_offset": 0.03, "between": False}]
    assert _held(away, max_offset=0.02)[1].tolist() == ["missed"]
    assert _held(away, max_offset=0.04)[1].tolist() == ["dropped on return"]


# -- the pads' segments against a solid -----------------------------------------------------------------


def _cube_planes(half=0.02):
    normals = np.vstack([np.eye(3), -np.eye(3)])
    return normals, np.full(6, half)


@pytest.mark.parametrize(
    ("a", "b", "crosses"),
    [
        ([-0.05, 0, 0], [0.05, 0, 0], True),  # straight through
        ([-0.05, 0.019, 0.019], [0.05, 0.019, 0.019], True),  # near an edge, inside
        ([-0.05, 0.021, 0], [0.05, 0.021, 0], False),  # beside it, parallel to a face
        ([-0.05, 0.02, 0], [0.05, 0.02, 0], True),  # along a face: touching counts
        ([-0.05, 0, 0], [-0.03, 0, 0], False),  # stops short
        ([-0.05, 0, 0], [-0.02, 0, 0], True),  # ends on the face
        ([0.0, 0.0, 0.0], [0.001, 0.0, 0.0], True),  # wholly inside
        ([-0.05, -0.05, 0], [0.05, 0.05, 0], True),  # diagonal through the centre
        ([-0.05, 0.0, 0.0], [0.0, 0.05, 0.0], False),  # diagonal past a corner
        ([-0.03, 0.0, 0.0], [0.0, 0.03, 0.0], True),  # diagonal cutting the corner
        ([0.03, 0.03, 0.03], [0.03, 0.03, 0.03], False),  # a point outside
    ],
)
def test_a_segment_crosses_a_convex_solid(a, b, crosses):
    warnings.simplefilter("error")  # a segment parallel to a face divides by zero: silently
    normals, offsets = _cube_planes()
    got = segments_cross_hull(np.array(a, dtype=float), np.array(b, dtype=float), normals, offsets)
    assert bool(got) is crosses
    # either way round, and in a batch
    assert bool(segments_cross_hull(np.array(b, dtype=float), np.array(a, dtype=float), normals, offsets)) is crosses
    batch = segments_cross_hull(np.array([a, a]), np.array([b, [9.0, 9.0, 9.0]]), normals, offsets)
    assert batch.shape == (2,) and bool(batch[0]) is crosses


def test_a_segment_against_a_mesh_hull():
    """The routine's planes come from a trimesh hull: a tilted box's corner region."""
    import trimesh

    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    box.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 4, [0, 0, 1]))
    hull = box.convex_hull
    normals = np.asarray(hull.face_normals)
    offsets = np.sum(normals * hull.vertices[hull.faces[:, 0]], axis=1)
    # turned 45 deg, the box reaches 2.83 cm along x, not 2 cm along the diagonal y = x at 2 cm
    assert segments_cross_hull(np.array([0.027, -0.01, 0]), np.array([0.027, 0.01, 0]), normals, offsets)
    assert not segments_cross_hull(np.array([0.02, 0.01, 0]), np.array([0.03, 0.02, 0]), normals, offsets)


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
    the descent: a still hand with its fingers 4 cm apart, and a 4 cm cube that sits where ``script`` puts
    it at the episode's end (before the routine steps), once the fingers closed and at the end."""

    HAND = np.array([0.0, 0.0, 0.08])

    def __init__(self, cfg, start, script):
        import trimesh

        from wgps.scene.robot import GripperGeometry

        self.cfg = cfg
        self.script = np.asarray(script, dtype=np.float64)  # [3 phases, W, 3] object positions [m]
        self.num_worlds = W = self.script.shape[1]
        unturned = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (W, 4))
        self.object_start = np.concatenate([np.asarray(start, dtype=np.float64), unturned], axis=1)
        self.initial_q = np.zeros((W, 7))
        self.gripper = GripperGeometry()
        # The finger bodies: the pads' inner faces 2 cm either side of the hand, from 6 cm below it upwards.
        fingers = [[0.0, side * 0.02, self.HAND[2] - 0.06, 0.0, 0.0, 0.0, 1.0] for side in (1.0, -1.0)]
        self.finger_body = np.arange(2 * W).reshape(W, 2)
        body_q = np.array(fingers * W)
        self.state_0 = type("State", (), {"joint_q": _Array(np.zeros(9)), "body_q": _Array(body_q)})()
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


#: world: (start, at the episode's end, closed, at the end) object positions [m], reason "held", reason "lifted".
#: The cube's centre is 2 cm above its frame; the hand's grasp centre is at z = 8 cm.
AT_HAND, FAR = [0.0, 0.0, 0.06], [0.10, 0.0, 0.0]
WORLDS = [
    ([0, 0, 0.06], AT_HAND, AT_HAND, AT_HAND, "held", "held"),
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.08, 0.0, 0.06], "dropped on return", "dropped on return"),  # 8 cm off
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.0, 0.0, 0.01], "slipped", "slipped"),  # 5 cm down, lifted 1 cm
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.0, 0.0, 0.075], "moved in hand", "held"),  # 1.5 cm up in the hand
    ([0, 0, 0.0], [0.03, 0.0, 0.0], FAR, FAR, "pushed away", "pushed away"),
    ([0, 0, 0.0], [0.005, 0.0, 0.0], FAR, FAR, "missed", "missed"),
    ([0.03, 0, 0.06], AT_HAND, AT_HAND, AT_HAND, "pushed away", "held"),  # pushed 3 cm, then held
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.04, 0.0, 0.06], "dropped on return", "held"),  # beside the pads, 4 cm off
    # the pads' edges: 3.5 cm wide (the cube's near face 1 mm inside, then 1 mm outside), 8 cm long (its
    # bottom face 1 mm below the fingertips, then 1 mm above)
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.0365, 0.0, 0.06], "moved in hand", "held"),
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.0385, 0.0, 0.06], "dropped on return", "held"),
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.0, 0.0, 0.099], "moved in hand", "held"),
    ([0, 0, 0.06], AT_HAND, AT_HAND, [0.0, 0.0, 0.101], "dropped on return", "held"),
]


@pytest.mark.parametrize("judgement", ["held", "lifted"])
def test_the_routine_judges_what_it_measured(judgement):
    """GraspRoutine.run on scripted object positions: its verdict per world is the judgement's on what it
    measured, and each world is decided by another condition."""
    from wgps.config import WorldConfig, load_config
    from wgps.grasp.routine import GraspRoutine

    overrides = ["grasp.solver=featherstone", "grasp.descend=false", "grasp.close_steps=2"]
    overrides += ["grasp.return_steps=2", "grasp.hold_steps=1", f"grasp.judgement={judgement}"]
    cfg = load_config(WorldConfig, None, overrides)
    g = cfg.grasp
    assert (g.min_lift, g.max_offset, g.max_slip, g.max_push, PUSHED_AWAY) == (0.05, 0.06, 0.01, 0.02, 0.02)
    start = [w[0] for w in WORLDS]
    script = [[w[k] for w in WORLDS] for k in (1, 2, 3)]
    out = GraspRoutine(_ScriptedStepper(cfg, start, script)).run()
    expected = [w[4] if judgement == "held" else w[5] for w in WORLDS]
    assert out.reason.tolist() == expected, dict(lift=out.lift, offset=out.offset, slip=out.slip)
    assert out.success.tolist() == [r == "held" for r in expected]
    np.testing.assert_allclose(out.lift, [0.06, 0.06, 0.01, 0.075, 0.0, 0.0, 0.06, 0.06, 0.06, 0.06, 0.099, 0.101])
    np.testing.assert_allclose(out.pushed, [0.0, 0.0, 0.0, 0.0, 0.03, 0.005, 0.03, 0.0, 0, 0, 0, 0], atol=1e-12)
    slips = [0.0, 0.08, 0.05, 0.015, 0.0, 0.0, 0.0, 0.04, 0.0365, 0.0385, 0.039, 0.041]
    np.testing.assert_allclose(out.slip, slips, atol=1e-12)
    between = [True, False, True, True, False, False, True, False, True, False, True, False]
    assert out.between_pads.tolist() == between
    # the requested posture puts the cube's centre at the grasp centre where it started
    np.testing.assert_allclose(out.posture_offset[[0, 3, 6]], [0.0, 0.015, 0.03], atol=1e-12)
    if judgement == "held":
        verdict = judge_held(
            out.lift, out.closed_offset, out.pushed, out.slip, out.between_pads, 0.05, 0.06, 0.01, 0.02
        )
    else:
        verdict = judge_lifted(out.lift, out.offset, out.closed_offset, out.pushed, 0.05, 0.06)
    assert verdict[0].tolist() == out.success.tolist() and verdict[1].tolist() == out.reason.tolist()
