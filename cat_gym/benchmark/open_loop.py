"""Open-loop evaluation on held-out scene logs: ADE, FDE and collision rate (CaT's Table 3 metrics).

For every evaluated tick of the logs, the agent predicts its 10 waypoints (the
branch of the logged command) from the observation rendered from the log, and
they are compared with the expert's logged future:

* ADE: mean over the 10 points of the distance to the logged point, metres;
* FDE: the distance at the last point (2.5 s), metres;
* collision: whether the predicted trajectory overlaps a logged actor. The ego's
  box (its logged length and width) is placed on each predicted waypoint, heading
  along the trajectory (the previous heading where it moves less than 5 cm), and
  tested against the boxes of the vehicles and pedestrians (a square of twice
  their radius, as the collision criterion does) at the tick of that waypoint
  (0.25 s = 2.5 ticks apart, the nearest tick). The logged actors reacted to the
  expert, not to the prediction: this measures where a plan would run into the
  traffic as it was. The same test on the logged future itself gives
  ``expert_collision_rate``, the floor that the logs allow.

Means are over samples (every ``stride``-th usable tick of every log, usable = its
2.5 s future is logged). ``results.json`` (written atomically to ``out``)::

    {"agent", "mode": "open_loop", "data", "checkpoint", "stride", "num_logs", "num_samples",
     "summary": {"samples", "ade_m", "fde_m", "collision_rate", "expert_collision_rate"},
     "per_command": {command name: the same keys}, "turns": turn_summary(...), "stops": stop_summary(...),
     "recovery": recovery_summary(...), "logs": [{"file", the same keys}], "command"}

with rates in [0, 1]; ``cat-gym table`` reads it (columns ADE, FDE, Collision).
``turns`` says whether the plans bend as much as the expert's paths where those bend
(``turn_summary``: the slope of the predicted last waypoint's sideways offset on the
logged one over the samples turning more than 3 m, 1 when they bend alike).
``stops`` says whether the agent would stop where the expert stops (``stop_summary``), for an
agent with ``predict(batch)`` and ``would_brake(waypoints, brake_prob)`` (a learned waypoint agent:
its brake classifier and its controller's brake step), None for another.
``recovery`` says whether the plans lead back from a pose displaced 1 m to either side on straight
road (``recovery_summary``), where a drifting closed-loop drive finds itself.
An agent is evaluated open loop when it has ``predict_waypoints(batch) -> (B, 10, 2)``
and ``dataset_settings()`` (the ``SceneLogDataset`` arguments of its observation).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from cat_gym.benchmark.table import OPEN_LOOP_KEYS as METRIC_KEYS
from cat_gym.benchmark.table import OPEN_LOOP_MODE as MODE
from cat_gym.benchmark.table import summarize_open_loop
from cat_gym.data.dataset import SceneLogDataset
from cat_gym.data.scene_log import WAYPOINT_SPACING_TICKS, SceneLog
from cat_gym.world.geometry import box_corners, boxes_overlap, ego_to_world
from cat_gym.world.routes import COMMAND_NAMES
from cat_gym.world.state import PEDESTRIAN_RADIUS_M, Snapshot
from policies.losses import brake_labels

RESULTS = "results.json"
HEADING_MIN_STEP_M = 0.05
"""Below this step between waypoints the ego box keeps its previous heading."""
TURN_LATERAL_M = 3.0
"""A sample is a turn when its logged last waypoint lies more than this sideways (``turns`` of the results)."""
STRAIGHT_LATERAL_M = 0.5
"""A sample runs straight on when its logged last waypoint lies less than this sideways (``turns["straight"]``)."""


def lateral_gain(pred_y: np.ndarray, target_y: np.ndarray) -> float:
    """Least-squares slope through the origin of predicted on logged sideways offsets: 1 when
    the plans bend as much as the logged paths, under 1 when they bend less (nan when empty)."""
    pred_y, target_y = np.asarray(pred_y, np.float64), np.asarray(target_y, np.float64)
    denominator = float(np.sum(target_y**2))
    return float(np.sum(pred_y * target_y) / denominator) if denominator > 0 else math.nan


def turn_summary(pred_y: np.ndarray, target_y: np.ndarray, min_lateral_m: float = TURN_LATERAL_M) -> dict[str, Any]:
    """How far the plans bend in the turns: over the samples whose logged last waypoint lies more
    than ``min_lateral_m`` sideways, their count and ``lateral_gain`` of the last waypoints' y
    (ego frame, left positive), over all of them and over the left and right ones; and ``straight``: over the samples
    whose logged last waypoint lies less than ``STRAIGHT_LATERAL_M`` sideways, their count and ``bias_m``, the mean of
    predicted minus logged y there (positive: the plans lean left where the path runs straight on)."""
    pred_y, target_y = np.asarray(pred_y, np.float64), np.asarray(target_y, np.float64)
    out: dict[str, Any] = {"min_lateral_m": min_lateral_m}
    for name, mask in (("all", np.abs(target_y) > min_lateral_m), ("left", target_y > min_lateral_m), ("right", target_y < -min_lateral_m)):
        gain = lateral_gain(pred_y[mask], target_y[mask])
        out[name] = {"samples": int(mask.sum()), "lateral_gain": None if math.isnan(gain) else gain}
    straight = np.abs(target_y) < STRAIGHT_LATERAL_M
    out["straight"] = {"samples": int(straight.sum()),
                       "bias_m": float(np.mean(pred_y[straight] - target_y[straight])) if straight.any() else None}
    return out


STANDING_MPS = 0.5
"""A sample stands below this logged speed (``stops`` of the results), else it moves."""
RECOVERY_OFFSET_M = 1.0
"""``recovery`` of the results: the ego is displaced this far to each side."""
RECOVERY_SPEED_BANDS = {"slow": (STANDING_MPS, 3.0), "fast": (3.0, math.inf)}
"""``recovery``'s speed bands (m/s, logged speed)."""
RECOVERY_SAMPLES = 256
"""At most this many samples per speed band in ``recovery`` (evenly spaced over the evaluated ones)."""


def recovery_gain(displaced: np.ndarray, centred: np.ndarray, displaced_label: np.ndarray, centred_label: np.ndarray) -> float | None:
    """How much of the way back a plan leads from a displaced pose: the mean change of the plans' last-waypoint
    sideways offset from the undisplaced to the displaced pose, over the labels' mean change (1: as far back as the
    label, 0: no turn back; None when empty or the labels do not change)."""
    displaced, centred, displaced_label, centred_label = (np.asarray(a, np.float64) for a in (displaced, centred, displaced_label, centred_label))
    if not displaced.size or float(np.mean(displaced_label - centred_label)) == 0.0:
        return None
    return float(np.mean(displaced - centred) / np.mean(displaced_label - centred_label))


def recovery_summary(predict: Callable[[dict[str, torch.Tensor]], np.ndarray], dataset: SceneLogDataset, positions: Sequence[int],
                     offset_m: float = RECOVERY_OFFSET_M, max_samples: int = RECOVERY_SAMPLES, batch_size: int = 64) -> dict[str, Any]:
    """Whether the plans lead back to the logged path from a pose displaced sideways, a drift a closed-loop drive
    meets and the expert's logs never show. Over the samples of ``positions`` that move straight on (logged speed in a
    ``RECOVERY_SPEED_BANDS`` band, last waypoint less than ``STRAIGHT_LATERAL_M`` sideways; up to ``max_samples`` per
    band, evenly spaced), each is rendered as logged and displaced ``offset_m`` to the left and to the right
    (``SceneLogDataset.sample(pose_offset=...)``, labels leading back by the last waypoint); per band: ``samples``,
    ``lean_m`` (the undisplaced plans' mean last-waypoint y, left positive) and, per side, ``recovery_gain``
    (``recovery_gain``: 1 as far back as the labels) and ``predicted_y_m`` (the displaced plans' mean last-waypoint y;
    the labels' is about -+offset_m)."""
    from torch.utils.data import default_collate

    bands: dict[str, list[tuple[int, int]]] = {name: [] for name in RECOVERY_SPEED_BANDS}
    for position in positions:
        log_index, t = dataset.locate(int(position))
        log = dataset.log(log_index)
        if abs(float(log.waypoints(t)[-1, 1])) >= STRAIGHT_LATERAL_M:
            continue
        speed = float(log.speed(t)[0])
        for name, (low, high) in RECOVERY_SPEED_BANDS.items():
            if low <= speed < high:
                bands[name].append((log_index, t))

    def last_y(samples: list[tuple[int, int]], lateral: float) -> tuple[np.ndarray, np.ndarray]:
        pred, label = [], []
        for start in range(0, len(samples), batch_size):
            items = [dataset.to_tensors(dataset.sample(li, t, pose_offset=(lateral, 0.0) if lateral else None))
                     for li, t in samples[start:start + batch_size]]
            batch = default_collate(items)
            pred.append(np.asarray(predict(batch), np.float64)[:, -1, 1])
            label.append(batch["waypoints"].numpy()[:, -1, 1])
        return np.concatenate(pred), np.concatenate(label)

    out: dict[str, Any] = {"offset_m": offset_m, "max_samples": max_samples}
    for name, samples in bands.items():
        if len(samples) > max_samples:
            samples = [samples[i] for i in np.linspace(0, len(samples) - 1, max_samples).round().astype(int)]
        band: dict[str, Any] = {"speed_mps": list(RECOVERY_SPEED_BANDS[name]), "samples": len(samples)}
        if samples:
            centred, centred_label = last_y(samples, 0.0)
            band["lean_m"] = float(centred.mean())
            for side, lateral in (("from_left", offset_m), ("from_right", -offset_m)):
                pred, label = last_y(samples, lateral)
                band[side] = {"recovery_gain": recovery_gain(pred, centred, label, centred_label), "predicted_y_m": float(pred.mean())}
        out[name] = band
    return out


def stop_summary(agent_brakes: np.ndarray, expert_stops: np.ndarray, speed_mps: np.ndarray) -> dict[str, Any]:
    """Whether the agent would stop where the expert stops, over the samples that move and those that stand
    (``STANDING_MPS``): their count, the share where the expert stops (its target speed is 0), the share of those where
    the agent brakes too (``brakes_when_expert_stops``: a stop it would miss otherwise) and the share of the others where
    the agent brakes (``brakes_when_expert_goes``); None where a share has no sample."""
    agent_brakes, expert_stops = np.asarray(agent_brakes, bool), np.asarray(expert_stops, bool)
    speed_mps = np.asarray(speed_mps, np.float64)

    def share(values: np.ndarray) -> float | None:
        return float(values.mean()) if values.size else None

    out: dict[str, Any] = {"standing_below_mps": STANDING_MPS}
    for name, mask in (("moving", speed_mps >= STANDING_MPS), ("standing", speed_mps < STANDING_MPS)):
        stops, goes = mask & expert_stops, mask & ~expert_stops
        out[name] = {"samples": int(mask.sum()), "expert_stops": share(expert_stops[mask]),
                     "brakes_when_expert_stops": share(agent_brakes[stops]), "brakes_when_expert_goes": share(agent_brakes[goes])}
    return out


def displacement_errors(pred: torch.Tensor | np.ndarray, target: torch.Tensor | np.ndarray) -> tuple[Any, Any]:
    """Per-sample ADE and FDE (metres) of waypoints (N, T, 2) against targets (N, T, 2); torch or numpy in, same out."""
    if tuple(pred.shape) != tuple(target.shape) or len(pred.shape) != 3 or pred.shape[-1] != 2:
        raise ValueError(f"expected predictions and targets of the same shape (N, T, 2), got {tuple(pred.shape)} and {tuple(target.shape)}")
    if isinstance(pred, torch.Tensor):
        dist = torch.linalg.vector_norm(pred.float() - torch.as_tensor(target).float(), dim=-1)
    else:
        dist = np.hypot(*(np.asarray(pred, np.float64) - np.asarray(target, np.float64)).transpose(2, 0, 1))
    return dist.mean(-1), dist[:, -1]


def trajectory_boxes(waypoints: np.ndarray, ego: np.ndarray) -> np.ndarray:
    """World-frame corners (T, 4, 2) of the ego box on each ego-frame waypoint (T, 2).

    ``ego`` is ``Snapshot.ego`` of the tick the waypoints start from ``[x, y, yaw, speed,
    steer, length, width]``; each box heads from the previous point (the ego's centre
    for the first) to its own, or keeps the previous heading below ``HEADING_MIN_STEP_M``."""
    wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    x, y, yaw, _, _, length, width = (float(v) for v in ego)
    steps = np.diff(np.vstack([np.zeros((1, 2)), wp]), axis=0)
    heading = np.zeros(len(wp))
    previous = 0.0
    for k, (dx, dy) in enumerate(steps):
        if math.hypot(dx, dy) >= HEADING_MIN_STEP_M:
            previous = math.atan2(dy, dx)
        heading[k] = previous
    world = ego_to_world(wp, x, y, yaw)
    return box_corners(world[:, 0], world[:, 1], heading + yaw, np.full(len(wp), length), np.full(len(wp), width))


def actor_corners(snapshot: Snapshot) -> np.ndarray:
    """(N + M, 4, 2) world-frame boxes of the snapshot's vehicles and pedestrians."""
    v, p = snapshot.vehicle_pose, snapshot.pedestrian_pose
    d = 2.0 * PEDESTRIAN_RADIUS_M
    vehicles = box_corners(v[:, 0], v[:, 1], v[:, 2], snapshot.vehicle_size[:, 0], snapshot.vehicle_size[:, 1]).reshape(-1, 4, 2)
    pedestrians = box_corners(p[:, 0], p[:, 1], p[:, 2], np.full(len(p), d), np.full(len(p), d)).reshape(-1, 4, 2)
    return np.concatenate([vehicles, pedestrians])


def stack_steps(actors: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The actor boxes of every waypoint step in one array (N, 4, 2) and the step of each (N,)."""
    counts = [len(a) for a in actors]
    if not sum(counts):
        return np.zeros((0, 4, 2)), np.zeros(0, np.int64)
    return np.concatenate([a.reshape(-1, 4, 2) for a in actors]), np.repeat(np.arange(len(actors)), counts)


def _circles(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N, 2) and half diagonals (N,) of boxes (N, 4, 2)."""
    return corners.mean(axis=1), 0.5 * np.hypot(*(corners[:, 0] - corners[:, 2]).T)


def _collides(boxes: np.ndarray, corners: np.ndarray, step: np.ndarray, circles: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
    if not len(corners):
        return False
    centres, radii = circles if circles is not None else _circles(corners)
    ego_centres, ego_radii = _circles(boxes)
    # only boxes whose bounding circles meet go to the exact test
    gap = ego_centres[step] - centres
    reach = ego_radii[step] + radii
    near = np.einsum("ij,ij->i", gap, gap) <= reach * reach
    return bool(near.any() and boxes_overlap(boxes[step[near]], corners[near]).any())


def trajectory_collides(boxes: np.ndarray, actors: Sequence[np.ndarray]) -> bool:
    """Whether any ego box ``boxes[k]`` (4, 2) overlaps any of ``actors[k]`` (N_k, 4, 2)."""
    return _collides(np.asarray(boxes, np.float64), *stack_steps(actors))


def waypoint_ticks(t: int, num: int, last_tick: int) -> list[int]:
    """The log tick nearest to each waypoint time ``t + 2.5 k`` (k = 1..num), at most ``last_tick``."""
    return [min(math.floor(t + WAYPOINT_SPACING_TICKS * k + 0.5), last_tick) for k in range(1, num + 1)]


class _ActorCache:
    """Actor boxes of recent ticks of each log, read 64 ticks at a time (samples arrive in order)."""

    def __init__(self, chunk: int = 64, keep: int = 512):
        self.chunk, self.keep = chunk, keep
        self.boxes: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()

    def get(self, log: SceneLog, log_index: int, tick: int) -> np.ndarray:
        key = (log_index, tick)
        if key not in self.boxes:
            stop = min(len(log), tick + self.chunk)
            for k, snap in zip(range(tick, stop), log.snapshots(tick, stop)):
                self.boxes[(log_index, k)] = actor_corners(snap)
                self.boxes.move_to_end((log_index, k))
            while len(self.boxes) > self.keep:
                self.boxes.popitem(last=False)
        return self.boxes[key]


class _Indexed(Dataset):
    """The samples ``indices`` of a dataset, each with its ``index`` in the dataset."""

    def __init__(self, dataset: SceneLogDataset, indices: Sequence[int]):
        self.dataset, self.indices = dataset, list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        sample = self.dataset[self.indices[i]]
        sample["index"] = torch.tensor(self.indices[i])
        return sample


@dataclass
class OpenLoopConfig:
    agent: str = "teacher"
    """An agent with ``predict_waypoints`` (``policies.agents.AGENTS`` name or ``module:factory``)."""
    data: str = "data/val"
    """Held-out scene logs (a folder or one file)."""
    checkpoint: str | None = None
    out: str = "runs/open_loop"
    stride: int = 1
    """Every stride-th usable tick of each log (1: all)."""
    batch_size: int = 64
    workers: int = 1
    """DataLoader workers rendering the observations (0: in this process)."""
    agent_kwargs: dict = field(default_factory=dict)


def evaluate_open_loop(cfg: OpenLoopConfig, progress: bool = True) -> dict[str, Any]:
    """ADE, FDE and collision rates of an agent on held-out logs; returns the results (also ``out/results.json``)."""
    from cat_gym.files import atomic_write_json
    from policies.agents import make_agent

    for key in ("stride", "batch_size"):
        value = getattr(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{key} must be a positive integer, got {value!r}")
    if isinstance(cfg.workers, bool) or not isinstance(cfg.workers, int) or cfg.workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {cfg.workers!r}")
    agent = make_agent(cfg.agent, cfg.checkpoint, cfg.agent_kwargs)
    open_loop_capable = callable(getattr(agent, "predict_waypoints", None)) and callable(getattr(agent, "dataset_settings", None))
    if not open_loop_capable:
        raise ValueError(f"agent {cfg.agent!r} cannot be evaluated open loop: it has no predict_waypoints(batch) and dataset_settings()")
    dataset = SceneLogDataset(cfg.data, **agent.dataset_settings(), require_valid_waypoints=True)
    indices = []
    start = 0
    for ticks in dataset.ticks_per_log.tolist():
        indices.extend(range(start, start + ticks, cfg.stride))
        start += ticks
    if not indices:
        raise ValueError(f"no tick of the logs in {cfg.data} has a logged 2.5 s future: nothing to evaluate")
    loader = DataLoader(_Indexed(dataset, indices), batch_size=cfg.batch_size, num_workers=cfg.workers, shuffle=False)
    actors = _ActorCache()
    per_log: dict[int, dict[str, float]] = {}
    per_command: dict[int, dict[str, float]] = {}
    last_y: list[tuple[np.ndarray, np.ndarray]] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(indices), desc=f"{agent.name} open loop", unit="sample", disable=not progress)
    judges_stops = callable(getattr(agent, "predict", None)) and callable(getattr(agent, "would_brake", None))
    stops: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for batch in loader:
        if judges_stops and "target_speed" in batch:
            predicted = agent.predict(batch)
            pred = torch.as_tensor(predicted["waypoints"]).float()
            brake = predicted["brake_prob"]
            brakes = [agent.would_brake(w, None if brake is None else float(brake[i])) for i, w in enumerate(pred.numpy())]
            stops.append((np.array(brakes, bool), brake_labels(batch["target_speed"]).numpy() > 0.5, batch["speed"].reshape(-1).numpy()))
        else:
            pred = torch.as_tensor(agent.predict_waypoints(batch)).float()
        target = batch["waypoints"]
        ade, fde = displacement_errors(pred, target)
        pred_np, target_np = pred.numpy(), target.numpy()
        last_y.append((pred_np[:, -1, 1], target_np[:, -1, 1]))
        for i, index in enumerate(batch["index"].tolist()):
            log_index, t = dataset.locate(index)
            log = dataset.log(log_index)
            ego = log.ego[t]
            corners, step = stack_steps([actors.get(log, log_index, k) for k in waypoint_ticks(t, pred_np.shape[1], len(log) - 1)])
            circles = _circles(corners)
            hit = _collides(trajectory_boxes(pred_np[i], ego), corners, step, circles)
            expert_hit = _collides(trajectory_boxes(target_np[i], ego), corners, step, circles)
            values = {"ade_m": float(ade[i]), "fde_m": float(fde[i]), "collision_rate": float(hit), "expert_collision_rate": float(expert_hit)}
            for table, key in ((per_log, log_index), (per_command, int(batch["command"][i]))):
                row = table.setdefault(key, {"samples": 0, **{k: 0.0 for k in METRIC_KEYS}})
                row["samples"] += 1
                for k, v in values.items():
                    row[k] += v
        bar.update(len(batch["index"]))
    bar.close()
    recovery = recovery_summary(agent.predict_waypoints, dataset, indices, batch_size=cfg.batch_size)
    dataset.close()

    def means(row: dict[str, float]) -> dict[str, Any]:
        return {"samples": int(row["samples"]), **{k: row[k] / row["samples"] for k in METRIC_KEYS}}

    from cat_gym.benchmark.evaluate import run_provenance

    logs = [{"file": dataset.paths[i].name, **means(per_log[i])} for i in sorted(per_log)]
    command = (f"cat-gym evaluate --agent {cfg.agent} --open-loop --data {cfg.data} --stride {cfg.stride}"
               + (f" --checkpoint {cfg.checkpoint}" if cfg.checkpoint else "") + f" --out {cfg.out}")
    results = {"agent": agent.name, "mode": MODE, "data": str(cfg.data), "checkpoint": cfg.checkpoint, "stride": cfg.stride,
               "num_logs": len(logs), "num_samples": len(indices), "summary": summarize_open_loop(logs),
               "per_command": {COMMAND_NAMES[c]: means(per_command[c]) for c in sorted(per_command)},
               "turns": turn_summary(np.concatenate([p for p, _ in last_y]), np.concatenate([t for _, t in last_y])),
               "stops": stop_summary(*(np.concatenate(column) for column in zip(*stops))) if stops else None,
               "recovery": recovery, "logs": logs,
               "wall_s": round(time.perf_counter() - t0, 1), "command": command,
               "provenance": run_provenance(command, getattr(agent, "checkpoint", None))}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / RESULTS, results)
    return results
