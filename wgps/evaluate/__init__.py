"""Evaluating controllers and policies: ``python -m wgps.evaluate`` (see :mod:`wgps.evaluate.cli`).

- :mod:`~wgps.evaluate.trials`: :func:`run_trials`, N trials of any controller on one object (also
  training's final evaluation);
- :mod:`~wgps.evaluate.baselines`: the open-loop planner, and the policy with its image blanked or
  showing the object at the pose given to the planner;
- :mod:`~wgps.evaluate.cache`: measured cells kept by content hash, so evaluations resume;
- :mod:`~wgps.evaluate.reports`: Wilson intervals, the success and robustness tables and plots.
"""

from __future__ import annotations
