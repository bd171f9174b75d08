"""Analytic against fitted dynamics: held-out prediction errors, and trajectory optimisation on each.

    wgps compare-dynamics prediction|trajopt [options]

``prediction``: one-step and k-step errors of each model fitted on the same trajectories.
``trajopt``: the C-step alone on each model, success against samples drawn and against wall time.
Each target has its own options (``wgps compare-dynamics TARGET --help``).
"""

TARGETS = {
    "prediction": "wgps.cli.compare_dynamics.prediction",
    "trajopt": "wgps.cli.compare_dynamics.trajopt",
}
