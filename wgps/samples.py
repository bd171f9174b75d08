"""The Samples container shared by every stage of the algorithm."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wgps.errors import WgpsError


@dataclass
class Samples:
    """N sampled trajectories of T steps.

    ``x[n, t]`` is the state before action ``u[n, t]``; ``x[n, t + 1]`` the state after it.
    """

    x: np.ndarray
    """[N, T, dX] states (float64)."""
    u: np.ndarray
    """[N, T, dU] actions: joint torques on top of gravity compensation [N m] (float64)."""
    obs_image: np.ndarray | None = None
    """[N, T, H, W, 3] uint8 camera images, if rendered."""
    grasp_success: np.ndarray | None = None
    """[N] bool grasp outcome, if the grasp routine ran."""
    condition: np.ndarray | None = None
    """[N] index of the condition each sample was drawn in."""
    placement: np.ndarray | None = None
    """[N, 3] the object placement [dx, dy, yaw] ([m], [m], [rad]) each sample was drawn at."""
    obs: np.ndarray | None = None
    """[N, T, dX] the states as a policy observed them (eef terms against the believed grasping
    posture) when that differs from ``x``; None: the same as ``x``."""
    obs_features: np.ndarray | None = None
    """[N, T, F] float32 the feature points the acting policy computed from ``obs_image`` (its conv layers
    as they were when it sampled); None: not recorded (another controller acted)."""

    def observed(self) -> np.ndarray:
        """[N, T, dX] what a policy observed: ``obs``, or ``x`` where they are the same."""
        return self.x if self.obs is None else self.obs

    def __post_init__(self):
        self.x = np.asarray(self.x, dtype=np.float64)
        self.u = np.asarray(self.u, dtype=np.float64)
        if self.x.ndim != 3 or self.u.ndim != 3 or self.x.shape[:2] != self.u.shape[:2]:
            raise WgpsError(
                f"Samples need x [N, T, dX] and u [N, T, dU] with matching N, T; got {self.x.shape}, {self.u.shape}"
            )

    @property
    def N(self) -> int:
        return self.x.shape[0]

    @property
    def T(self) -> int:
        return self.x.shape[1]

    @property
    def dX(self) -> int:
        return self.x.shape[2]

    @property
    def dU(self) -> int:
        return self.u.shape[2]

    def take(self, index) -> Samples:
        """The samples at ``index`` (array of sample indices or a slice)."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return Samples(*(pick(getattr(self, f.name)) for f in dataclasses.fields(Samples)))

    @staticmethod
    def concatenate(parts: list[Samples]) -> Samples:
        """The samples of ``parts`` one after another (optional fields kept where every part has them)."""

        def join(name):
            if name == "obs" and any(p.obs is not None for p in parts):
                return np.concatenate([p.observed() for p in parts])
            if any(getattr(p, name) is None for p in parts):
                return None
            return np.concatenate([getattr(p, name) for p in parts])

        return Samples(*(join(f.name) for f in dataclasses.fields(Samples)))
