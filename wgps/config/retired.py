"""The config keys that were removed (:data:`RETIRED_KEYS`): when, why, where the measurement lives and the
default they had. Data only; :mod:`wgps.config.load` rejects them in config files and overrides and drops
them from old snapshots, :func:`wgps.config.reference.retired_markdown` lists them (``docs/removed.md``).
"""

from __future__ import annotations

import typing


class Retired(typing.NamedTuple):
    """A config key that was removed, as :data:`RETIRED_KEYS` lists it."""

    removed: str
    """When (YYYY-MM-DD)."""
    reason: str
    """Why, in one line."""
    measured: str | None
    """Where the measurement that retired it lives (a results/ folder); None: it needed none."""
    default: object = None
    """The value it had by default, which the code that is left behaves as: a snapshot holding it is read
    as if without the key. :data:`ANY_VALUE`: any value is (the key never changed what a run did)."""


#: :attr:`Retired.default` of a key no value of which changed what a run did.
ANY_VALUE = object()

#: Dotted keys that older versions had and saved in their config snapshots (``config.json``, a ``policy.pt``'s
#: "config"): when each was removed, why, where its measurement lives and its old default. A TOML file or an
#: override that sets one is rejected (it would have no effect); :func:`from_snapshot` drops one at its old
#: default and rejects a snapshot holding another value (its run did what this code cannot do).
RETIRED_KEYS: dict[str, Retired] = {
    "algorithm.eval_rollouts": Retired(
        "2026-12-14",
        "it was never read: the final evaluation runs algorithm.samples_per_condition rollouts per condition",
        None,
        ANY_VALUE,
    ),
    "grasp.free_closing": Retired(
        "2026-12-24",
        'closing free-yaw grasps along the camera\'s depth ("camera_depth") dropped more parts than the '
        "preferred direction, which every grasp now takes",
        "results/given_pose/camera_depth/",
        "preferred",
    ),
    "algorithm.pose_error_share": Retired(
        "2026-12-24",
        "giving the pose error to only a share of the samples trained worse policies than giving it to every one",
        "results/vision_mask/pose_error_share_05/",
        1.0,
    ),
    "policy.conv_lr_scale": Retired(
        "2026-12-24",
        "a smaller learning rate for the conv layers in the full S-steps showed no gain",
        "results/vision_mask/conv_lr_01/",
        1.0,
    ),
    "policy.linear_skip": Retired(
        "2026-12-24",
        "a linear map from the observed state to the torques beside the FC layers showed no gain",
        "results/vision_mask/linear_skip/",
        False,
    ),
    "policy.vision_points": Retired(
        "2026-12-24",
        "the vision head's estimate of the grasp as a policy input gained in one cell only, and unseen parts lost",
        "results/vision_points/",
        False,
    ),
    "policy.vision_points_anchor": Retired(
        "2026-12-24",
        "holding the vision head's estimate to the true grasp while the conv layers train was worse",
        "results/vision_points/anchor/",
        0.0,
    ),
    "policy.vision_points_train_head": Retired(
        "2026-12-24",
        "training the vision head on the samples' true grasp in the S-step was worse",
        "results/vision_points/trained_head/",
        False,
    ),
    "policy.feature_dropout": Retired(
        "2026-12-24",
        "hiding feature points in the S-step was worse",
        "results/vision_mask/feature_dropout_025/",
        0.0,
    ),
    "policy.average_iterations": Retired(
        "2026-12-24",
        "the mean weights of the last S-steps' policies showed no gain over the last policy",
        "results/new_schedule/average/",
        1,
    ),
    "policy.replay_iterations": Retired(
        "2026-12-24",
        "regressing the S-step on earlier iterations' samples as well was worse",
        "results/new_schedule/replay/",
        1,
    ),
}
