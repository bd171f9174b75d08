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

from wgps.config import PolicyConfig, WorldConfig
from wgps.controller import Controller
from wgps.errors import WgpsError
from wgps.files import atomic_write
from wgps.policy.networks import CORRECTION_SCALE, PolicyNet, images_to_tensor
from wgps.policy.sstep import precision_weighted_loss
from wgps.samples import Samples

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
        self._believed: np.ndarray | None = None
        """[W, 9] the believed grasping posture's points [m] of the episode :meth:`begin` started."""

    # -- acting -----------------------------------------------------------------------------

    def features(self, images: np.ndarray) -> torch.Tensor:
        """Feature points [B, 64] of uint8 images [B, H, W, 3] (no gradient)."""
        with torch.no_grad():
            return torch.cat(
                [self.net.encoder(images_to_tensor(images[i : i + CHUNK])) for i in range(0, len(images), CHUNK)]
            )

    def mean_actions(
        self,
        images: np.ndarray,
        x: np.ndarray,
        features: torch.Tensor | None = None,
        believed: np.ndarray | None = None,
    ) -> np.ndarray:
        """Mean torques [B, 7] for images [B, H, W, 3] and states x [B, 32]; ``features``: the images'
        feature points if already computed (:meth:`features`); ``believed`` [B, 9]: the believed grasping
        posture's points [m] (read only by a net with ``vision_points``)."""
        with torch.no_grad():
            state = torch.as_tensor(x, dtype=torch.float32)
            u = self.net.forward_features(
                self.features(images) if features is None else features, state, as_tensor(believed)
            )
        return u.double().numpy()

    def begin(self, world) -> None:
        self._believed = world.believed_target_points.reshape(world.num_worlds, 9)

    def act(
        self, x: np.ndarray, t: int, noise: np.ndarray | None = None, image: np.ndarray | None = None
    ) -> np.ndarray:
        self._acted_on = self.features(image)
        u = self.mean_actions(image, x, self._acted_on, self._believed)
        if noise is not None:
            u = u + noise * np.sqrt(self.var)
        return u

    def last_features(self) -> np.ndarray | None:
        return None if self._acted_on is None else self._acted_on.numpy()

    def points_errors(self, samples: Samples, every: int = 10) -> np.ndarray | None:
        """[N] the vision head's mean error [cm] on each sample's true grasping posture's 3 points, over every
        ``every``-th time step, from the feature points this policy acted on (or computes from the images);
        None for a net without the head (``vision_points``) or samples without their true points. The points
        are the posture at the sample's start: an object the arm pushed has moved from them."""
        if self.net.points is None or samples.targets is None:
            return None
        if samples.obs_features is not None:
            features = torch.from_numpy(samples.obs_features[:, ::every].reshape(-1, samples.obs_features.shape[2]))
        else:
            images = samples.obs_image[:, ::every]  # [N, T / every, H, W, 3]
            features = self.features(images.reshape(-1, *images.shape[2:]))
        with torch.no_grad():
            estimate = self.net.object_points(features).numpy().reshape(samples.N, -1, 3, 3)
        return 100 * np.linalg.norm(estimate - samples.targets.reshape(-1, 1, 3, 3), axis=-1).mean(axis=(1, 2))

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
        current_precision: np.ndarray | None = None,
        believed: np.ndarray | None = None,
        targets: np.ndarray | None = None,
    ) -> list[float]:
        """Precision-weighted regression of the mean action onto the controllers' mean actions.

        Args:
            images: [B, H, W, 3] uint8; x: [B, 32] states; u_target: [B, 7] the controllers' mean
            actions there [N m]; precision: [B, 7, 7] the controllers' inverse action covariances.
            train_conv: train the whole network (else the conv layers stay frozen and their
            feature points are computed once, or taken from ``features`` [B, 64]).
            current_precision: [n, 7, 7] the current controllers' precisions, which set the policy's
            variance; None: ``precision`` (the regression may also hold older iterations' targets).
            believed: [B, 9] the believed grasping posture's points [m] (read with ``vision_points``).
            targets: [B, 9] the true grasping posture's points [m]: the vision head's estimate is held to them
            with weight ``cfg.vision_points_anchor`` where the conv layers train, and in every S-step where the
            head trains too (``cfg.vision_points_train_head``; see PolicyConfig).
        Returns the loss of every Adam step (the precision-weighted regression's, without the anchor).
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
        believed_t = as_tensor(believed)
        anchor = cfg.vision_points_anchor if net.points is not None and (train_conv or net.points_trained) else 0.0
        if anchor > 0 and targets is None:
            raise ValueError("policy.vision_points_anchor needs the true grasping posture's points")
        targets_t = as_tensor(targets) if anchor > 0 else None
        params = [{"params": net.head_parameters()}]
        if anchor > 0 and net.points_trained:
            params.append({"params": list(net.points.parameters())})
        if train_conv:
            # Adam moves every weight by about lr per step whatever its gradient: at lr 1e-3 three S-steps
            # changed the pre-trained conv weights by 27-68% of their size.
            params.insert(0, {"params": list(net.encoder.parameters()), "lr": cfg.lr * cfg.conv_lr_scale})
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
            anchored = 0.0
            if targets_t is not None:  # on every feature point: the head reads them all
                anchored = anchor * ((net.object_points(f) - targets_t[idx]) / CORRECTION_SCALE).pow(2).mean()
            if cfg.feature_dropout > 0:
                f = drop_feature_points(f, cfg.feature_dropout, rng)
            pred = net.forward_features(f, state[idx], None if believed_t is None else believed_t[idx])
            loss = precision_weighted_loss(pred, target[idx], prc[idx])
            opt.zero_grad()
            (loss + anchored).backward()
            opt.step()
            losses.append(float(loss.detach()))
        # GPS: the policy's variance is the inverse of the mean precision's diagonal.
        self.var = 1.0 / np.diag((precision if current_precision is None else current_precision).mean(axis=0))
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


def as_tensor(a: np.ndarray | None) -> torch.Tensor | None:
    return None if a is None else torch.as_tensor(a, dtype=torch.float32)


def drop_feature_points(features: torch.Tensor, p: float, rng: np.random.Generator) -> torch.Tensor:
    """Feature points [B, 64] (x, y of 32 points) with each point, in each row with probability ``p``,
    replaced by its mean over the batch: a dropped point says nothing about this image, and the kept
    ones keep their scale, so the net acting on every point needs no rescaling (unlike zeroing, which
    would put the point at the image's centre)."""
    B, n = features.shape
    drop = torch.as_tensor(rng.random((B, n // 2)) < p).repeat_interleave(2, dim=1)
    return torch.where(drop, features.mean(dim=0, keepdim=True).expand(B, n), features)


def mean_policy(states: list[dict], image_height: int) -> GaussianPolicy:
    """A policy with the mean weights of ``states`` (:meth:`GaussianPolicy.state_dict`, oldest first) and the
    last one's variance and observation normalisation."""
    nets = [s["net"] for s in states]
    mean = {k: torch.stack([n[k] for n in nets]).mean(0) if v.is_floating_point() else v for k, v in nets[-1].items()}
    policy = GaussianPolicy(
        PolicyNet(image_height, linear_skip="skip.weight" in mean, vision_points="points_mean" in mean)
    )
    policy.load_state_dict({**states[-1], "net": mean})
    return policy


def policy_net(cfg: WorldConfig) -> PolicyNet:
    """A new :class:`PolicyNet` of the shape ``cfg.policy`` asks for."""
    p = cfg.policy
    return PolicyNet(
        cfg.camera.height,
        linear_skip=p.linear_skip,
        vision_points=p.vision_points,
        points_trained=p.vision_points_train_head,
    )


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
    from wgps.config import ConfigError, from_snapshot

    path = policy_file(path)
    if not path.is_file():
        raise WgpsError(f"no trained policy at {path} (train one with python -m wgps.train)")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
        cfg = from_snapshot(WorldConfig, saved["config"])
        policy = GaussianPolicy(policy_net(cfg))
        policy.load_state_dict(saved["policy"])
        policy.camera = saved.get("camera")
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 -- whatever makes the file unreadable is the user's to see
        raise WgpsError(f"cannot read policy {path}: {type(exc).__name__}: {exc}") from None
    return policy, cfg
