"""The per-condition pieces of the algorithm loop: the step adjustment and what the C-step is given."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import linear_problem

from wgps.algorithm import adjusted_step_mult
from wgps.controller import LinearGaussianController
from wgps.cost import CostConfig, GraspCost
from wgps.dynamics.base import LinearDynamics
from wgps.rollout import condition_info
from wgps.samples import Samples
from wgps.trajopt import TrajOptConfig, estimate_cost, update

T, dX, dU = 8, 4, 2


@pytest.fixture(scope="module")
def step():
    """(old reference, this iteration's reference improving on it, TrajInfo, predicted improvement)."""
    _, _, _, _, info = linear_problem(T, dX, dU, seed=1)
    rng = np.random.default_rng(2)
    old = LinearGaussianController(
        0.1 * rng.normal(size=(T, dU, dX)), rng.normal(size=(T, dU)), np.tile(np.eye(dU), (T, 1, 1))
    )
    new = update(info, old, 1.0, TrajOptConfig(kl_step=0.05))[0]
    improvement = estimate_cost(old, info) - estimate_cost(new, info)
    assert improvement > 1.0  # measured: 27
    return old, new, info, improvement


def test_first_iteration_keeps_the_step_multiplier(step):
    _, new, info, _ = step
    for mult in (0.37, 1.0, 4.0):
        assert adjusted_step_mult(None, new, info, -10.0, mult, TrajOptConfig()) == mult


def test_step_grows_when_the_new_samples_confirm_the_prediction(step):
    old, new, info, _ = step
    # Same model and grasp cost as last iteration: the actual improvement is the predicted one.
    assert adjusted_step_mult((old, info, 1.0), new, info, 1.0, 1.0, TrajOptConfig()) == pytest.approx(5.0)
    assert adjusted_step_mult((old, info, 1.0), new, info, 1.0, 3.0, TrajOptConfig()) == pytest.approx(10.0)  # max


def test_step_shrinks_when_the_grasp_cost_eats_the_improvement(step):
    old, new, info, gain = step
    # The grasp term of this iteration's samples is worse by the whole predicted gain: no improvement.
    assert adjusted_step_mult((old, info, -10.0), new, info, -10.0 + gain, 1.0, TrajOptConfig()) == pytest.approx(0.5)
    # ... by half of it: the step is kept.
    half = adjusted_step_mult((old, info, -10.0), new, info, -10.0 + gain / 2, 1.0, TrajOptConfig())
    assert half == pytest.approx(1.0)


def test_actual_improvement_is_measured_on_the_new_model(step):
    old, new, info, gain = step
    # The new samples' model charges every step gain / T more: the predicted gain does not come.
    worse = dataclasses.replace(info, cc=info.cc + gain / T)
    assert adjusted_step_mult((old, info, 0.0), new, worse, 0.0, 2.0, TrajOptConfig()) == pytest.approx(1.0)
    # Had last iteration's model been the same as this one's, the prediction would have come true (x5).
    assert adjusted_step_mult((old, worse, 0.0), new, worse, 0.0, 2.0, TrajOptConfig()) == pytest.approx(10.0)


class _FixedDynamics:
    """A dynamics model whose fit returns a fixed LinearDynamics and remembers what it was given."""

    shared = True

    def __init__(self, dyn):
        self.dyn, self.seen = dyn, []

    def fit(self, samples):
        self.seen.append(samples)
        return self.dyn


def test_condition_info_charges_a_failed_grasp_and_keeps_the_initial_state():
    rng = np.random.default_rng(0)
    N, steps = 3, 5
    x = np.repeat(rng.normal(0.0, 0.05, size=(1, steps, 32)), N, axis=0)
    x[2] += rng.normal(0.0, 0.01, size=(steps, 32))
    u = np.repeat(rng.normal(size=(1, steps, 7)), N, axis=0)
    S = Samples(x, u, grasp_success=np.array([True, False, False]))
    dyn = LinearDynamics(np.zeros((steps, 32, 39)), np.zeros((steps, 32)), np.tile(np.eye(32), (steps, 1, 1)))
    model = _FixedDynamics(dyn)
    cost = GraspCost(CostConfig())
    info, per_sample, grasp = condition_info(S, model, cost, initial_state_var=1e-4)
    assert model.seen == [S] and info.dynamics is dyn
    # Samples 0 and 1 moved alike: only the grasp term tells them apart, and the held grasp is cheaper.
    held, missed = cost.grasp_term(np.array([True, False]))
    assert held < missed
    assert per_sample[0] - per_sample[1] == pytest.approx(held - missed)
    assert per_sample[1] == pytest.approx(cost.eval(x[1:2], u[1:2]).l.sum() + missed)
    assert grasp == pytest.approx((held + 2 * missed) / 3)
    # The initial state: the samples' mean and spread, floored by initial_state_var.
    assert np.allclose(info.x0mu, x[:, 0].mean(axis=0))
    assert np.allclose(info.x0sigma, np.cov(x[:, 0].T, bias=True) + 1e-4 * np.eye(32))


def test_conditions_are_drawn_afresh_like_the_test_placements():
    """``placements = "random"``: every iteration its own placements (within the spread, any yaw) for
    ``objects_per_iteration`` objects drawn at random; the same seed draws the same; samples per
    condition held per object, or split with ``sample_split = "shared"``."""
    from wgps.algorithm import Algorithm
    from wgps.config import PROJECT_ROOT, WorldConfig, load_config

    path = PROJECT_ROOT / "configs" / "mdgps_primitives.toml"
    cfg = load_config(WorldConfig, path)
    algo = Algorithm(cfg)
    assert algo.M == 15 * 3 and algo.N == 3
    draws = []
    for _ in range(3):
        active = algo.draw_conditions()
        assert len(active) == 9 and len(algo.active_objects()) == 3
        placements = np.array([algo.conditions[m].placement for m in active])
        assert (
            np.abs(placements[:, :2]).max() <= 0.05
            and (0 <= placements[:, 2]).all()
            and (placements[:, 2] < np.pi).all()
        )
        draws.append((active, placements))
    assert not np.allclose(draws[0][1], draws[1][1])
    assert len({tuple(a) for a, _ in draws}) > 1, "the objects of an iteration are drawn, not fixed"
    again = Algorithm(cfg)
    active = again.draw_conditions()
    assert active == draws[0][0] and np.array_equal([again.conditions[m].placement for m in active], draws[0][1])
    assert Algorithm(load_config(WorldConfig, path, ["algorithm.sample_split=shared"])).N == 2  # 3 / 3, at least 2


def test_checkpoints_name_project_parts_relative_to_the_project():
    """A run resumes from another checkout (a worktree, a moved clone): the checkpoint keeps a part inside
    the project relative to its root, and reads it back as this checkout's path."""
    from wgps.algorithm import _local, _portable
    from wgps.config import PROJECT_ROOT

    part = PROJECT_ROOT / "scenes/parts/primitives/primitives_box_0.usda"
    assert part.is_file()
    assert _portable(str(part)) == "scenes/parts/primitives/primitives_box_0.usda"
    assert _local(_portable(str(part))) == str(part)
    for kept in ("cylinder", "/elsewhere/part.stl"):  # catalogue names and a user's own files stay as given
        assert _portable(kept) == kept and _local(kept) == kept


def test_pose_errors_are_drawn_in_the_disc_and_the_yaw_range():
    """algorithm.pose_error_radius / pose_error_yaw: every training sample's posture error lies in the disc and
    the yaw range, from the run's pose stream alone (three draws of n each: radius, angle, yaw); off, none is
    drawn."""
    from types import SimpleNamespace

    from wgps.algorithm import Algorithm
    from wgps.config import AlgorithmConfig, WorldConfig

    def draw(radius, yaw, needs_images=True):
        a = AlgorithmConfig(pose_error_radius=radius, pose_error_yaw=yaw)
        rng = np.random.default_rng(0)
        owner = SimpleNamespace(cfg=WorldConfig(algorithm=a), needs_images=needs_images, pose_rng=rng)
        return Algorithm.pose_errors(owner, 4000), rng

    (xy, yaw), rng = draw(0.03, 0.5)
    assert xy.shape == (4000, 3) and (xy[:, 2] == 0).all()
    assert np.linalg.norm(xy, axis=1).max() <= 0.03 and np.abs(yaw).max() <= 0.5
    assert (np.linalg.norm(xy, axis=1) > 0).all()
    again = np.random.default_rng(0)
    again.uniform(size=3 * 4000)
    assert rng.uniform() == again.uniform()  # the stream moved by exactly the three draws
    assert draw(0.0, 0.0)[0] == (None, None) and draw(0.03, 0.5, needs_images=False)[0] == (None, None)


def test_random_colours_reach_the_training_jobs_alone(monkeypatch):
    """algorithm.random_colours = 0.5: a training job draws about half of its worlds' objects in a random
    colour and the others in their own (NaN rows), from a stream of its own; the final evaluation sees every
    object in its own colour, and with a share of 0 no job carries colours."""
    from wgps.config import PROJECT_ROOT, WorldConfig, load_config
    from wgps.mdgps import MDGPSAlgorithm

    class Stop(Exception):
        pass

    def jobs_of(share, itr):
        cfg = load_config(
            WorldConfig, PROJECT_ROOT / "configs" / "mdgps_cylinder.toml", [f"algorithm.random_colours={share}"]
        )
        algo = MDGPSAlgorithm(cfg)
        jobs = []

        def run(js):
            jobs.extend(js)
            raise Stop

        monkeypatch.setattr(algo.pool, "run", run)
        algo.draw_conditions()
        with pytest.raises(Stop):
            algo.run_jobs(itr)
        return jobs

    jobs = jobs_of(0.5, 0)
    colours = np.concatenate([job.colours for job in jobs])
    assert colours.shape == (sum(len(job.placements) for job in jobs), 3)
    random = np.isfinite(colours).all(axis=1)
    assert random.any() and not random.all() and (np.isnan(colours[~random])).all()
    assert (colours[random] >= 0).all() and (colours[random] <= 1).all()
    assert all(job.colours is None for job in jobs_of(0.5, None))
    assert all(job.colours is None for job in jobs_of(0.0, 0))


def test_mdgps_reuses_the_feature_points_its_policy_sampled_with(monkeypatch):
    """The policy's linearisation and a frozen S-step take the feature points the policy acted on, while
    its conv layers are the ones it sampled with; otherwise (the controllers sampled, or the conv layers
    trained since) they are computed from the images."""
    from wgps.config import PROJECT_ROOT, WorldConfig, load_config
    from wgps.mdgps import MDGPSAlgorithm

    algo = MDGPSAlgorithm(load_config(WorldConfig, PROJECT_ROOT / "configs" / "mdgps_cylinder.toml"))
    images = np.random.default_rng(0).integers(0, 256, (2, 3, 150, 150, 3), dtype=np.uint8)
    acted_on = algo.policy.features(images.reshape(6, 150, 150, 3)).numpy().reshape(2, 3, 64)
    samples = Samples(np.zeros((2, 3, 32)), np.zeros((2, 3, 7)), obs_image=images, obs_features=acted_on)
    computed = []
    features = algo.policy.features
    monkeypatch.setattr(algo.policy, "features", lambda im: computed.append(len(im)) or features(im))

    assert algo.acting_controller(algo.active_objects()[0], 1) is algo.policy
    np.testing.assert_array_equal(algo._features(samples).numpy(), acted_on.reshape(6, 64))
    assert computed == []
    algo._encoder_version += 1  # a full S-step trained the conv layers after sampling
    np.testing.assert_array_equal(algo._features(samples).numpy(), acted_on.reshape(6, 64))
    assert computed == [6]
    algo.acting_controller(algo.active_objects()[0], 0)  # the first iteration: the controllers sample
    algo._feature_cache = None
    algo._features(samples)
    assert computed == [6, 6]


def test_a_failed_c_step_takes_the_step_of_size_zero_its_kl_reference(monkeypatch, capsys):
    """A condition whose LQR fails gets its KL reference as its controller (the step of size zero), not the
    controller it had: under random placements that one was made for another placement, and MDGPS's S-step
    regresses the policy onto whatever controller a condition holds. The other conditions step as usual."""
    import wgps.algorithm as algorithm
    from wgps.algorithm import Algorithm
    from wgps.config import PROJECT_ROOT, WorldConfig, load_config
    from wgps.trajopt import TrajOptError
    from wgps.workers import JobResult

    cfg = load_config(WorldConfig, PROJECT_ROOT / "configs" / "mdgps_cylinder.toml")
    algo = Algorithm(cfg)
    active = algo.draw_conditions()
    monkeypatch.setattr(algo, "draw_conditions", lambda: active)
    Tc = cfg.sim.horizon
    rng = np.random.default_rng(0)

    def controller():
        return LinearGaussianController(
            rng.normal(size=(Tc, 7, 32)), rng.normal(size=(Tc, 7)), np.tile(np.eye(7), (Tc, 1, 1))
        )

    refs = {m: controller() for m in active}
    before = {m: algo.states[m].controller for m in active}
    stepped = {m: controller() for m in active}
    failing = active[1]
    N = 2
    samples = Samples(np.zeros((N, Tc, 32)), np.zeros((N, Tc, 7)), grasp_success=np.zeros(N, bool))
    outcome = type("Outcome", (), {"reach_xy": np.full(N, 0.01)})()
    trials = type("Trials", (), {"samples": samples, "outcome": outcome})()
    infos = {m: (None, np.zeros(N), 0.0) for m in active}
    result = JobResult(trials, infos, {m: {} for m in active}, 0.0)
    monkeypatch.setattr(algo, "run_jobs", lambda itr: {"cylinder": result})
    monkeypatch.setattr(algo, "kl_references", lambda itr, s: refs)
    monkeypatch.setattr(algorithm, "adjusted_step_mult", lambda *a: 1.0)

    def update(info, ref, step_mult, cfg, eta):
        m = next(k for k, r in refs.items() if r is ref)
        if m == failing:
            raise TrajOptError("Q_uu is not positive definite")
        return stepped[m], eta, 0.5, None

    monkeypatch.setattr(algorithm, "update", update)
    stats = algo.iteration(0)
    assert stats.cstep_kept == 1 and "keeps its controller" in capsys.readouterr().err
    assert algo.states[failing].controller is refs[failing] is not before[failing]
    assert all(algo.states[m].controller is stepped[m] for m in active if m != failing)
