"""Analytic against fitted dynamics: prediction errors, trajectory optimisation on each, the linearisation.

    wgps compare-dynamics prediction|trajopt|linearisation [options]

``prediction``: one-step and k-step errors of each model fitted on the same trajectories.
``trajopt``: the C-step alone on each model, success against samples drawn and against wall time.
``linearisation``: one episode's Jacobians by Newton's tape, finite differences and MuJoCo's, timed and
checked against central differences, per part of the episode.
Each target has its own options (``wgps compare-dynamics TARGET --help``).
"""

TARGETS = {
    "prediction": "wgps.cli.compare_dynamics.prediction",
    "trajopt": "wgps.cli.compare_dynamics.trajopt",
    "linearisation": "wgps.cli.compare_dynamics.linearisation",
}
