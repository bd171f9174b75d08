"""Write a ``policy.pt`` from an MDGPS run's checkpoints: the policy after its last or its previous
iteration, or the mean weights of the two (what ``policy.average_iterations = 2`` would have trained).

    python tools/checkpoint_policy.py RUN --which previous --out runs/select/itr16.pt
    python tools/checkpoint_policy.py RUN --which mean --out runs/select/mean.pt

A run keeps two checkpoints (``checkpoint.pkl`` and ``checkpoint.prev.pkl``), so these are the
policies of its last two iterations. The file carries the run's config, code version and camera view,
as the run's own ``policy.pt`` does, so ``python -m wgps.evaluate --policy FILE`` runs it.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import torch

from wgps.errors import WgpsError
from wgps.policy.policy import load_policy, mean_policy, policy_file, save_policy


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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="MDGPS training run folder")
    p.add_argument("--which", choices=("last", "previous", "mean"), default="previous")
    p.add_argument("--out", type=Path, required=True, help="policy file to write")
    args = p.parse_args(argv)
    try:
        _, cfg = load_policy(args.run)  # the finished run's policy.pt: its config, code and camera are kept
        saved = torch.load(policy_file(args.run), map_location="cpu", weights_only=False)
        (i_prev, prev), (i_last, last) = (
            checkpoint_policy_state(args.run, n) for n in ("checkpoint.prev.pkl", "checkpoint.pkl")
        )
        # The mean of one state is that state exactly.
        states, what = {
            "previous": ([prev], f"iteration {i_prev}"),
            "last": ([last], f"iteration {i_last}"),
            "mean": ([prev, last], f"mean of iterations {i_prev} and {i_last}"),
        }[args.which]
        policy = mean_policy(states, cfg.camera.height)
        save_policy(args.out, policy, saved["config"], saved["code"], saved.get("camera"))
    except WgpsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: the policy of {args.run}, {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
