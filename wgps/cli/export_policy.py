"""Write a policy.pt from an MDGPS run's checkpoints: its last or its previous iteration.

    wgps export-policy RUN [--which last|previous] --out FILE.pt

A run keeps two checkpoints (``checkpoint.pkl`` and ``checkpoint.prev.pkl``), so these are the
policies of its last two iterations. The file carries the run's config, code version and camera view,
as the run's own ``policy.pt`` does, so ``wgps evaluate --policy FILE`` runs it.
"""

from __future__ import annotations

import pickle
from pathlib import Path

from wgps.errors import WgpsError

SHARED = {"out": None}
USES_WARP = False


def add_arguments(p) -> None:
    p.add_argument("run", type=Path, help="MDGPS training run folder (finished: it holds policy.pt)")
    p.add_argument("--which", choices=("last", "previous"), default="previous", help="which iteration's policy")
    # --out: the policy file to write (required)


def checkpoint_policy_state(run: Path, name: str) -> tuple[int, dict]:
    """(iteration, the live policy's state) of one of the run's checkpoint files."""
    path = run / name
    if not path.is_file():
        raise WgpsError(f"{run} holds no {name}: not an MDGPS run folder with two completed iterations")
    with open(path, "rb") as f:
        ckpt = pickle.load(f)
    if "policy" not in ckpt.get("algorithm", {}):
        raise WgpsError(f"{path} holds no policy: it is a trajectory-only (trajopt) run")
    return ckpt["iteration"], ckpt["algorithm"]["policy"]


def run(args) -> int:
    # deferred: torch loads only when the command runs, not for --help
    import torch

    # deferred: as above
    from wgps.policy.policy import GaussianPolicy, load_policy, policy_file, policy_net, save_policy

    if args.out is None:
        raise WgpsError("--out FILE.pt is required: where to write the policy")
    _, cfg = load_policy(args.run)  # the finished run's policy.pt: its config, code and camera are kept
    saved = torch.load(policy_file(args.run), map_location="cpu", weights_only=False)
    name = {"previous": "checkpoint.prev.pkl", "last": "checkpoint.pkl"}[args.which]
    iteration, state = checkpoint_policy_state(args.run, name)
    policy = GaussianPolicy(policy_net(cfg))
    policy.load_state_dict(state)
    save_policy(args.out, policy, saved["config"], saved["code"], saved.get("camera"))
    print(f"wrote {args.out}: the policy of {args.run}, iteration {iteration}")
    return 0
