"""The Gaussian visuomotor policy pi(u | image, x) = N(net(image, x), diag(var)), its S-step and its file.

The network is :class:`~wgps.policy.networks.PolicyNet`; the diagonal variance is set from the
controllers' precisions as GPS does (the inverse of their mean precision's diagonal).

``policy.pt`` (:func:`save_policy`, :func:`load_policy`) holds the policy's state (weights,
variance, observation normalisation), the config snapshot of the run that trained it and the
code version(s) that did.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from wgps.config import ConfigError, PolicyConfig, WorldConfig, from_snapshot
from wgps.controller import Controller
from wgps.errors import WgpsError
from wgps.files import atomic_write
from wgps.policy.networks import PolicyNet, images_to_tensor
from wgps.policy.sstep import precision_weighted_loss

#: Images per forward pass when evaluating many (keeps the conv activations' memory bounded).
CHUNK = 128


class GaussianPolicy(Controller):
    """A :class:`PolicyNet` with a diagonal action covariance; acts on batched worlds."""

    needs_image = True
    observes = True

    def __init__(self, net: PolicyNet, var: np.ndarray | None = None):
        self.net = net
        self.var = np.ones(7) if var is None else np.asarray(var, dtype=np.float64)
        self.normalised = False
        """Whether the observation normalisation is fixed (by the first S-step)."""
        self.camera: dict | None = None
        """The camera view it was trained on (``policy.pt``'s); None: not recorded."""
        self._acted_on: torch.Tensor | None = None
        """[W, 64] the feature points of the latest :meth:`act`'s images."""

    # -- acting -----------------------------------------------------------------------------

    def features(self, images: np.ndarray) -> torch.Tensor:
        """Feature points [B, 64] of uint8 images [B, H, W, 3] (no gradient)."""
        with torch.no_grad():
            return torch.cat(
                [self.net.encoder(images_to_tensor(images[i : i + CHUNK])) for i in range(0, len(images), CHUNK)]
            )

    def mean_actions(self, images: np.ndarray, x: np.ndarray, features: torch.Tensor | None = None) -> np.ndarray:
        """Mean torques [B, 7] for images [B, H, W, 3] and states x [B, 32]; ``features``: the images'
        feature points if already computed (:meth:`features`)."""
        with torch.no_grad():
            state = torch.as_tensor(x, dtype=torch.float32)
            u = self.net.forward_features(self.features(images) if features is None else features, state)
        return u.double().numpy()

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        self._acted_on = self.features(image)
        u = self.mean_actions(image, x, self._acted_on)
        if noise is not None:
            u = u + noise * np.sqrt(self.var)
        return u

    def last_features(self) -> np.ndarray | None:
        return None if self._acted_on is None else self._acted_on.numpy()

    # -- the S-step -----------------------------------------------------------------------

    def fit(
        self,
        images: np.ndarray,
        x: np.ndarray,
        u_target: np.ndarray,
        precision: np.ndarray,
        cfg: PolicyConfig,
        train_conv: bool,
        rng: np.random.Generator,
        features: torch.Tensor | None = None,
    ) -> list[float]:
        """Precision-weighted regression of the mean action onto the controllers' mean actions.

        Args:
            images: [B, H, W, 3] uint8; x: [B, 32] states; u_target: [B, 7] the controllers' mean
            actions there [N m]; precision: [B, 7, 7] the controllers' inverse action covariances.
            train_conv: train the whole network (else the conv layers stay frozen and their
            feature points are computed once, or taken from ``features`` [B, 64]).
        Returns the loss of every Adam step.
        """
        net = self.net
        if not self.normalised:
            net.obs_mean.copy_(torch.as_tensor(x.mean(axis=0), dtype=torch.float32))
            net.obs_std.copy_(torch.as_tensor(x.std(axis=0) + 1e-3, dtype=torch.float32))
            self.normalised = True
        # Precision scaled to unit mean trace keeps the learning rate's meaning across iterations.
        scale = np.trace(precision, axis1=1, axis2=2).mean() / precision.shape[1]
        prc = torch.as_tensor(precision / scale, dtype=torch.float32)
        target = torch.as_tensor(u_target, dtype=torch.float32)
        state = torch.as_tensor(x, dtype=torch.float32)
        params = [{"params": net.head_parameters()}]
        if train_conv:
            params.insert(0, {"params": list(net.encoder.parameters())})
        opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        if train_conv:
            features = None
        elif features is None:
            features = self.features(images)
        steps = cfg.full_sstep_iterations if train_conv else cfg.sstep_iterations
        losses = []
        for _ in range(steps):
            idx = rng.integers(0, len(x), min(cfg.batch_size, len(x)))
            f = net.encoder(images_to_tensor(images[idx])) if train_conv else features[idx]
            pred = net.forward_features(f, state[idx])
            loss = precision_weighted_loss(pred, target[idx], prc[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        # GPS: the policy's variance is the inverse of the mean precision's diagonal.
        self.var = 1.0 / np.diag(precision.mean(axis=0))
        return losses

    def state_dict(self) -> dict:
        return {
            "net": {k: v.clone() for k, v in self.net.state_dict().items()},
            "var": self.var.copy(),
            "normalised": self.normalised,
        }

    def load_state_dict(self, s: dict) -> None:
        self.net.load_state_dict(s["net"])
        self.var = s["var"].copy()
        self.normalised = s["normalised"]


def policy_net(cfg: WorldConfig) -> PolicyNet:
    """A new :class:`PolicyNet` for ``cfg``'s camera image."""
    return PolicyNet(cfg.camera.height)


# -- policy.pt ---------------------------------------------------------------------------------


def policy_file(path: Path) -> Path:
    """A training run folder's ``policy.pt``, or ``path`` itself if it is the file."""
    path = Path(path)
    return path / "policy.pt" if path.is_dir() else path


def save_policy(path: Path, policy: GaussianPolicy, config: dict, code: str, camera: dict | None = None) -> None:
    """Write ``policy.pt`` atomically: the policy's state, the run's config snapshot (``to_dict``), code
    version and the stage camera's view it was trained on (:meth:`~wgps.scene.stage.CameraSpec.view`)."""
    buf = io.BytesIO()
    torch.save({"policy": policy.state_dict(), "config": config, "code": code, "camera": camera}, buf)
    atomic_write(Path(path), buf.getvalue())


def camera_mismatch(trained: dict | None, stage_view: dict) -> str | None:
    """Why a policy trained under camera view ``trained`` cannot run under ``stage_view``; None if it can
    (the same view within 1 mm and 0.01 deg, or a policy file from before views were recorded)."""
    if trained is None:
        return None
    pose = np.asarray(trained["camera_to_world"]) - np.asarray(stage_view["camera_to_world"])
    fov = abs(trained["vertical_fov_deg"] - stage_view["vertical_fov_deg"])
    if np.abs(pose).max() <= 1e-3 and fov <= 1e-2:
        return None
    eye_t, eye_s = (np.asarray(v["camera_to_world"])[:3, 3].round(3).tolist() for v in (trained, stage_view))
    return (
        f"trained with the camera at {eye_t} (vertical field of view {trained['vertical_fov_deg']:.1f} deg), "
        f"the stage's is at {eye_s} ({stage_view['vertical_fov_deg']:.1f} deg)"
    )


def load_policy(path: Path) -> tuple[GaussianPolicy, WorldConfig]:
    """(policy, the config it was trained with) from a ``policy.pt`` or the run folder holding one."""
    path = policy_file(path)
    if not path.is_file():
        raise WgpsError(f"no trained policy at {path} (train one with wgps train)")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
        cfg = from_snapshot(WorldConfig, saved["config"], f"policy {path} (code {saved.get('code', 'unknown')})")
        policy = GaussianPolicy(policy_net(cfg))
        policy.load_state_dict(saved["policy"])
        policy.camera = saved.get("camera")
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 -- whatever makes the file unreadable is the user's to see
        raise WgpsError(f"cannot read policy {path}: {type(exc).__name__}: {exc}") from None
    return policy, cfg
