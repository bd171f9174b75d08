"""Evaluating controllers and policies, as ``wgps evaluate`` does (the command: :mod:`wgps.cli.evaluate`).

- :mod:`~wgps.evaluate.baselines`: the open-loop planner, and the policy with its image blanked or
  showing the object at the pose given to the planner;
- :mod:`~wgps.evaluate.cache`: measured cells kept by content hash, so evaluations resume;
- :mod:`~wgps.evaluate.reports`: Wilson intervals, the success and robustness tables and plots.
- :mod:`~wgps.evaluate.options`: the ``--objects`` list, the names of objects and policies in tables,
  the pose errors drawn (shared by the evaluating commands).

The trials themselves (:func:`~wgps.rollout.run_trials`, N trials of any controller on one object, also
training's final evaluation) live below, in :mod:`wgps.rollout`.
"""

from __future__ import annotations
