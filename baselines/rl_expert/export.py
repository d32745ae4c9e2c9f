"""``python -m baselines.rl_expert.export SRC DST``: a run's zip without its training state.

A ``cat-gym train rl`` checkpoint holds Adam's two moments beside the weights and the
envs' last observations (16 BEVs); the agent needs only the weights. The exported zip is what
``policies/checkpoints/rl_expert_cpu.zip`` ships: ``PPO.load`` reads it like any other
(training resumed from it starts Adam afresh).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def export(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Write ``dst``: the PPO zip ``src`` with an empty optimiser state and no last observations."""
    from baselines.rl_expert.agent import load_rl_expert
    from baselines.rl_expert.train import atomic_save

    model, _ = load_rl_expert(src)
    policy = model.policy
    policy.optimizer = type(policy.optimizer)(policy.parameters(), **policy.optimizer.defaults)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    atomic_save(model, dst, exclude=["_last_obs", "_last_original_obs", "_last_episode_starts", "ep_info_buffer", "ep_success_buffer"])
    return dst


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m baselines.rl_expert.export", description=__doc__.splitlines()[0])
    parser.add_argument("src", help="best.zip or last.zip of a cat-gym train rl run")
    parser.add_argument("dst", help="the zip to write")
    args = parser.parse_args(argv)
    path = export(args.src, args.dst)
    print(f"{path}: {path.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
