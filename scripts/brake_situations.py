"""Where a learned agent's brake classifier says stop, sorted by what the expert was doing: one column per checkpoint.

    python scripts/brake_situations.py CKPT [CKPT ...] [--data data/val] [--samples 1500] [--seed 0]

The samples are ``--samples`` random standing-and-staying ticks (``SceneLogDataset.stationary_mask``)
and as many other ticks of the logs, rendered with both observations. Each is sorted by the
expert's decision there (its target speed under ``BRAKE_TARGET_MPS``: it stops), whether the ego
moves (``STANDING_MPS``) and whether a red light lies on the BEV (more than ``RED_CELLS`` cells of
the full BEV's light channel at the red value): ``standing, red light`` is a wait at a red light,
``standing, other stop`` a wait behind a vehicle or at a junction, and so on. For each group and
checkpoint it prints the mean brake probability and the share above 0.5 (the agents brake above
it). A closed-loop drive that runs a red light after stopping for it lets go in the first group.

Any checkpoint of the camera students' model (``cat``, ``lbc``, ``bc``) or of the teacher reads
the samples; the teacher reads the BEV.
"""

from __future__ import annotations

import argparse

import numpy as np

RED_CELLS = 5
"""A BEV shows a red light when more than this many cells of its light channel hold the red value."""
RED_VALUE = 120
"""The light channel's value for red and yellow (``policies.losses.bev_segmentation``'s threshold)."""


def situation(speed_mps: float, expert_stops: bool, red_light: bool) -> str:
    """The group of a sample (see the module docstring)."""
    from cat_gym.benchmark.open_loop import STANDING_MPS

    where = "standing" if speed_mps < STANDING_MPS else "moving"
    if not expert_stops:
        return f"{where}, the expert goes"
    return f"{where}, {'red light' if red_light else 'other stop'}"


def main(argv: list[str] | None = None) -> None:
    import torch

    from cat_gym.data.dataset import SceneLogDataset
    from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS
    from cat_gym.training.common import load_checkpoint
    from policies.losses import BRAKE_TARGET_MPS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--data", default="data/val")
    parser.add_argument("--samples", type=int, default=1500, help="standing ticks, and as many others")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    dataset = SceneLogDataset(args.data, observation="both", preset="cpu", camera_size=(160, 90), require_valid_waypoints=True)
    stationary = dataset.stationary_mask()
    rng = np.random.default_rng(args.seed)
    picked = [rng.choice(np.flatnonzero(mask), min(args.samples, int(mask.sum())), replace=False) for mask in (stationary, ~stationary)]
    samples = [dataset[int(i)] for i in np.concatenate(picked)]
    light = BEV_CHANNEL_PRESETS["full"].index(14)
    groups = [situation(float(s["speed"]), float(s["target_speed"]) < BRAKE_TARGET_MPS, int((s["bev"][light] >= RED_VALUE).sum()) > RED_CELLS)
              for s in samples]
    names = sorted(set(groups))
    columns = []
    for path in args.checkpoints:
        model = _load(path, load_checkpoint)
        probs = []
        with torch.no_grad():
            for start in range(0, len(samples), 100):
                batch = {key: torch.stack([s[key] for s in samples[start:start + 100]]) for key in samples[0]}
                probs.append(torch.sigmoid(_brake_logit(model, batch)))
        columns.append(torch.cat(probs).numpy())
    print("| situation | samples | " + " | ".join(f"{p}: mean / share > 0.5" for p in args.checkpoints) + " |")
    print("|---|---:|" + "---:|" * len(columns))
    for name in names:
        mask = np.array([g == name for g in groups])
        cells = [f"{c[mask].mean():.2f} / {(c[mask] > 0.5).mean():.2f}" for c in columns]
        print(f"| {name} | {int(mask.sum())} | " + " | ".join(cells) + " |")


def _load(path: str, load_checkpoint):
    """The model of a student-shaped or teacher checkpoint, in eval mode."""
    ckpt = load_checkpoint(path)
    if ckpt["kind"] == "teacher":
        from policies.teacher_agent import load_teacher

        return load_teacher(path)[0]
    from policies.student.agent import load_student

    return load_student(path, ckpt["kind"])[0]


def _brake_logit(model, batch):
    from policies.teacher import Teacher

    if isinstance(model, Teacher):
        return model(batch["bev"], batch["speed"], batch["goal"])["brake_logit"]
    return model(batch["rgb_left"], batch["rgb_front"], batch["rgb_right"], batch["speed"], batch["goal"])["brake_logit"]


if __name__ == "__main__":
    main()
