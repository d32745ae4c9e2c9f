"""A torch ``Dataset`` over scene logs: observations rendered on the fly (DESIGN section 8).

Each sample is one tick of one log. Its observation is rendered from the logged
world state with the renderers and settings the envs use (``BevRenderer`` with the
envs' ego offset, ``CameraRenderer`` in the tick's logged weather), so it equals
what the live env returned at that tick, at whichever BEV preset, camera size or
weather the dataset asks for. Labels come from the log: the waypoints (the ego's own
future, or the expert's plan in logs where another agent drove), the action the driver
chose, the applied control and any extra labels.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from cat_gym.data.scene_log import DRIVER_LABELS, WAYPOINT_COUNT, WAYPOINT_SPACING_TICKS, SceneLog
from cat_gym.presets import PRESETS, bev_ego_offset_px
from cat_gym.sensors.bev import BevRenderer
from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS
from cat_gym.sensors.camera import CAMERA_NAMES, CameraRenderer, check_rig
from cat_gym.world.geometry import ego_to_world, world_to_ego
from cat_gym.world.towns import load_town
from cat_gym.world.weather import WEATHER_NAMES

OBSERVATIONS = ("teacher", "student", "both")
FUTURE_ACTIONS, FUTURE_ACTION_TICKS = 3, 5
"""``future_actions``: the actions logged 0.5, 1.0 and 1.5 s after a tick (TCP's future control steps)."""
LOG_SUFFIX = ".h5"
MAX_OPEN_LOGS = 32
"""Logs kept open per process (least recently used closed first)."""


def log_paths(paths_or_folder: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    """The scene-log files of a folder (``*.h5``, sorted by name), a single file, or a list of
    folders and files (kept in order, each folder's files sorted); a string may list several,
    separated by commas (``data/train,data/dagger1``)."""
    if isinstance(paths_or_folder, str) and "," in paths_or_folder:
        paths_or_folder = [part for part in paths_or_folder.split(",") if part]
    if isinstance(paths_or_folder, (str, os.PathLike)):
        root = Path(paths_or_folder)
        if root.is_dir():
            paths = sorted(p for p in root.iterdir() if p.suffix == LOG_SUFFIX and p.is_file())
        elif root.is_file():
            paths = [root]
        else:
            raise FileNotFoundError(f"no scene log or folder at {root}")
    else:
        items = [Path(p) for p in paths_or_folder]
        missing = [str(p) for p in items if not p.exists()]
        if missing:
            raise FileNotFoundError(f"no scene log at {', '.join(missing[:5])}" + (" ..." if len(missing) > 5 else ""))
        paths = [q for p in items for q in (log_paths(p) if p.is_dir() else [p])]
    if not paths:
        raise ValueError(f"no scene logs (*{LOG_SUFFIX}) in {paths_or_folder}")
    return paths


def split_by_route(paths_or_folder: str | os.PathLike | Iterable[str | os.PathLike], val_fraction: float = 0.1,
                   seed: int = 0) -> tuple[list[Path], list[Path]]:
    """Split scene logs into (train, validation) by file, so that no route (file) has ticks in both.

    ``round(val_fraction * n)`` files, at least one when ``val_fraction > 0`` and there
    are two files or more, drawn with ``seed``; each split is returned sorted.
    """
    if not 0.0 <= float(val_fraction) < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    paths = log_paths(paths_or_folder)
    n = len(paths)
    n_val = round(val_fraction * n)
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    val = {int(i) for i in order[:n_val]}
    return sorted(p for i, p in enumerate(paths) if i not in val), sorted(p for i, p in enumerate(paths) if i in val)


def _relabelled_ticks(log: SceneLog) -> np.ndarray:
    """(num_ticks,) bool: every tick of a log another agent drove and the expert labelled (``SceneLog.has_plan``), else none."""
    return np.full(log.num_ticks, log.has_plan)


class SceneLogDataset(Dataset):
    """All ticks of a set of scene logs as samples, rendered on the fly.

    Args:
        paths_or_folder: a folder (its ``*.h5`` files, sorted by name), one file, or a list of files.
        observation: ``teacher`` (``bev``), ``student`` (``rgb_left``, ``rgb_front``,
            ``rgb_right``) or ``both``; ``goal``, ``command`` and ``speed`` always.
        preset: ``paper`` or ``cpu`` (``cat_gym.presets.PRESETS``): the default
            ``bev_size``, ``pixels_per_meter`` and ``camera_size``.
        bev_size, pixels_per_meter, camera_size: override the preset (as the env settings).
        bev_channels: ``basic``, ``history``, ``forecast`` or ``full``.
        camera_rig: overrides of the default camera rig (as the env setting ``camera_rig``).
        weather_override: render every camera image in this weather instead of the
            logged one (augmentation); None keeps the logged weather of each tick.
        require_valid_waypoints: only ticks with a whole waypoint label
            (``SceneLog.valid_waypoints``: the 2.5 s future is logged, or the expert's plan is).
        in_memory: read every log whole into memory now (``SceneLog(in_memory=True)``):
            random ticks cost no file reads, and DataLoader workers forked afterwards
            share the arrays. For training on random ticks.

    A sample is a dict of tensors: the observation keys of the env (``bev`` uint8
    (C, H, W); ``rgb_*`` uint8 (3, H, W); ``goal`` float32 (2,); ``command`` int64 ();
    ``speed`` float32 (1,)) and the labels ``waypoints`` float32 (10, 2) (the ego's
    own future positions, ego frame, 0.25 s apart), ``waypoints_valid`` bool (),
    ``action`` float32 (2,) (chosen at this tick), ``previous_action`` float32 (2,) (chosen at the tick before, zeros at
    the first: the RL expert's state input), ``future_actions`` float32 (3, 2) (the
    actions of the logged drive 0.5, 1.0 and 1.5 s later, held at the log's last action;
    a displaced pose does not change them), ``control`` float32 (3,)
    ``[throttle, steer, brake]`` and every extra label of the logs (float32). Logs
    collected with the expert as labeller (``cat-gym collect --label expert``) carry the
    expert's plan, which is their ``waypoints`` (``SceneLog.waypoints``); they mix with
    expert logs, whose ``waypoints`` are the expert's own future (``DRIVER_LABELS`` are
    not sample keys).
    The last tick of a log has no action: ``action``, ``control`` and the extra labels are NaN there.

    Files are opened lazily in each process and renderers are built per town on
    first use, so each ``DataLoader`` worker builds its own.

    Weather: a ``CameraRenderer`` keeps the looks of its last 6 weathers; a shuffled
    dataset whose ticks span more weathers rebuilds a look on most samples (about
    50 ms at the paper size, 6 ms at the cpu size, measured on 2 CPU cores), so
    datasets of many weathers read in order, or with ``weather_override``, are far faster.
    """

    def __init__(self, paths_or_folder: str | os.PathLike | Iterable[str | os.PathLike], observation: str = "both", preset: str | None = "paper",
                 bev_size: int | None = None, pixels_per_meter: float | None = None, bev_channels: str = "full",
                 camera_size: tuple[int, int] | None = None, camera_rig: Mapping | None = None, weather_override: str | None = None,
                 require_valid_waypoints: bool = False, in_memory: bool = False):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation={observation!r} is invalid: expected one of {OBSERVATIONS}")
        if preset is not None and preset not in PRESETS:
            raise ValueError(f"preset={preset!r} is invalid: expected None or one of {tuple(PRESETS)}")
        if bev_channels not in BEV_CHANNEL_PRESETS:
            raise ValueError(f"bev_channels={bev_channels!r} is invalid: expected one of {tuple(BEV_CHANNEL_PRESETS)}")
        if weather_override is not None and weather_override not in WEATHER_NAMES:
            raise ValueError(f"weather_override={weather_override!r} is invalid: expected None or a weather name such as 'ClearNoon' "
                             f"(cat_gym.world.weather.WEATHER_NAMES)")
        sizes = dict(PRESETS[preset or "paper"])
        for key, value in (("bev_size", bev_size), ("pixels_per_meter", pixels_per_meter), ("camera_size", camera_size)):
            if value is not None:
                sizes[key] = value
        bev_ok = isinstance(sizes["bev_size"], int) and not isinstance(sizes["bev_size"], bool) and sizes["bev_size"] >= 8
        if not bev_ok:
            raise ValueError(f"bev_size={sizes['bev_size']!r} is invalid: expected an integer >= 8")
        if not (isinstance(sizes["pixels_per_meter"], (int, float)) and sizes["pixels_per_meter"] > 0):
            raise ValueError(f"pixels_per_meter={sizes['pixels_per_meter']!r} is invalid: expected a number > 0")
        size = sizes["camera_size"]
        if not (isinstance(size, (tuple, list)) and len(size) == 2 and all(isinstance(v, int) and v >= 16 for v in size)):
            raise ValueError(f"camera_size={size!r} is invalid: expected (width, height), integers >= 16")
        self.observation = observation
        self.bev_size = int(sizes["bev_size"])
        self.pixels_per_meter = float(sizes["pixels_per_meter"])
        self.camera_size = (int(sizes["camera_size"][0]), int(sizes["camera_size"][1]))
        self.bev_channels = bev_channels
        self.camera_rig = check_rig(camera_rig)
        self.weather_override = weather_override
        self.require_valid_waypoints = bool(require_valid_waypoints)
        self.renders_bev = observation in ("teacher", "both")
        self.renders_cameras = observation in ("student", "both")

        self.paths = log_paths(paths_or_folder)
        self.in_memory = bool(in_memory)
        self._held: dict[int, SceneLog] = {}
        ticks, towns, label_names = [], [], None
        for k, path in enumerate(self.paths):
            log = SceneLog(path, in_memory=self.in_memory)
            if self.in_memory:
                self._held[k] = log
            with log:
                usable = len(log)
                if self.require_valid_waypoints:  # the last ticks have no whole future (a plan: the last tick has none)
                    usable -= 1 if log.has_plan else int(np.ceil(WAYPOINT_COUNT * WAYPOINT_SPACING_TICKS))
                ticks.append(max(usable, 0))
                towns.append(log.town)
                names = tuple(name for name in log.label_names if name not in DRIVER_LABELS)
                if label_names is None:
                    label_names = names
                elif set(names) != set(label_names):
                    raise ValueError(f"the logs carry different extra labels ({sorted(label_names)} and {sorted(log.label_names)} in {path}): "
                                     "a batch needs the same keys in every sample")
        self.towns: list[str] = towns
        self.label_names: tuple[str, ...] = tuple(label_names or ())
        self.ticks_per_log = np.asarray(ticks, dtype=np.int64)
        self._ends = np.cumsum(self.ticks_per_log)
        self._init_process_state()

    def _init_process_state(self) -> None:
        self._pid = os.getpid()
        self._logs: OrderedDict[int, SceneLog] = OrderedDict()
        self._bev: dict[str, BevRenderer] = {}
        self._cameras: dict[str, CameraRenderer] = {}

    def __getstate__(self) -> dict:
        # open files and renderers stay in their process (spawned workers build their own)
        state = dict(self.__dict__)
        for key in ("_logs", "_bev", "_cameras"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._init_process_state()

    def __len__(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    def locate(self, index: int) -> tuple[int, int]:
        """(log index, tick) of sample ``index``."""
        n = len(self)
        index = int(index)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"sample {index} is out of range: this dataset has {n} samples")
        log_index = int(np.searchsorted(self._ends, index, side="right"))
        start = int(self._ends[log_index - 1]) if log_index else 0
        return log_index, index - start

    def log(self, log_index: int) -> SceneLog:
        """The open ``SceneLog`` of file ``log_index`` in this process."""
        if self.in_memory:
            return self._held[log_index]
        if self._pid != os.getpid():  # forked into a DataLoader worker: do not share the parent's files
            self._init_process_state()
        log = self._logs.get(log_index)
        if log is None:
            log = SceneLog(self.paths[log_index])
            self._logs[log_index] = log
            if len(self._logs) > MAX_OPEN_LOGS:
                self._logs.popitem(last=False)[1].close()
        else:
            self._logs.move_to_end(log_index)
        return log

    def bev_renderer(self, town: str) -> BevRenderer:
        if town not in self._bev:
            self._bev[town] = BevRenderer(load_town(town), size_px=self.bev_size, pixels_per_meter=self.pixels_per_meter,
                                          ego_offset_px=bev_ego_offset_px(self.bev_size), channels=self.bev_channels)
        return self._bev[town]

    def camera_renderer(self, town: str) -> CameraRenderer:
        if town not in self._cameras:
            self._cameras[town] = CameraRenderer(load_town(town), size=self.camera_size, rig=self.camera_rig)
        return self._cameras[town]

    def sample(self, log_index: int, t: int, pose_offset: tuple[float, float] | None = None, lead_back: int | None = None) -> dict[str, Any]:
        """Tick ``t`` of log ``log_index`` as numpy arrays (the observation exactly as the env's, then the labels).

        ``pose_offset`` ``(lateral_m, yaw_rad)``: the tick seen by an ego displaced that
        far to its left (negative: right) and turned that much counter-clockwise, the
        augmentation that shows recoveries a lane-centred expert never drove. The
        observation is rendered from the displaced pose, ``goal`` is the same world
        point in its frame, and ``waypoints`` lead back onto the logged path, reaching it
        at waypoint ``lead_back`` (None: the last; ``SceneLog.waypoints(from_pose=...)``).
        """
        log = self.log(log_index)
        history = log.history(t)
        pose = logged = None
        if pose_offset is not None:
            lateral, dyaw = (float(v) for v in pose_offset)
            logged = tuple(float(v) for v in log.ego_pose(t))
            x, y, yaw = logged
            pose = (x - math.sin(yaw) * lateral, y + math.cos(yaw) * lateral, yaw + dyaw)
            ego = history[-1].ego.copy()
            ego[:3] = pose
            history = history[:-1] + [dataclasses.replace(history[-1], ego=ego)]
        out: dict[str, Any] = {}
        if self.renders_cameras:
            cameras = self.camera_renderer(log.town)
            weather = self.weather_override or log.weather(t)
            if cameras.weather != weather:
                cameras.set_weather(weather)
            out.update(cameras.render(history))
        if self.renders_bev:
            out["bev"] = self.bev_renderer(log.town).render(history, log.route_ahead(t))
        out["goal"] = log.goal(t)
        if pose is not None:
            world = ego_to_world(out["goal"][None].astype(np.float64), *logged)
            out["goal"] = world_to_ego(world, *pose)[0].astype(np.float32)
        out["command"] = log.command(t)
        out["speed"] = log.speed(t)
        out["waypoints"] = log.waypoints(t, from_pose=pose, lead_back=lead_back)
        out["waypoints_valid"] = log.valid_waypoints(t)
        out["action"] = log.action(t)
        out["previous_action"] = log.action(t - 1) if t > 0 else np.zeros(2, np.float32)
        last = max(len(log) - 2, 0)  # the last tick has no action
        out["future_actions"] = np.nan_to_num(np.stack([log.action(min(t + k * FUTURE_ACTION_TICKS, last))
                                                        for k in range(1, FUTURE_ACTIONS + 1)]))
        out["control"] = log.control(t)
        labels = log.labels(t)
        out.update({name: labels[name] for name in self.label_names})
        return out

    def stationary_mask(self) -> np.ndarray:
        """(len(self),) bool: samples where the ego stands and stays (``SceneLog.stationary``)."""
        return self._tick_masks(SceneLog.stationary)[0]

    def turning_mask(self, lateral_m: float = 2.0) -> np.ndarray:
        """(len(self),) bool: samples whose logged future bends more than ``lateral_m`` sideways (``SceneLog.turning``)."""
        return self._tick_masks(lambda log: log.turning(lateral_m=lateral_m))[0]

    def relabelled_mask(self) -> np.ndarray:
        """(len(self),) bool: samples of logs another agent drove and the expert labelled (``SceneLog.has_plan``:
        ``cat-gym collect --label expert``)."""
        return self._tick_masks(_relabelled_ticks)[0]

    def training_masks(self, lateral_m: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``stationary_mask()``, ``turning_mask(lateral_m)`` and ``relabelled_mask()`` from one pass over the logs."""
        return self._tick_masks(SceneLog.stationary, lambda log: log.turning(lateral_m=lateral_m), _relabelled_ticks)

    def _tick_masks(self, *per_log: Callable[[SceneLog], np.ndarray]) -> tuple[np.ndarray, ...]:
        """For each function, its per-tick bool arrays ``f(log)`` of every log, each cut to the log's samples, joined."""
        parts: list[list[np.ndarray]] = [[] for _ in per_log]
        for log_index, count in enumerate(self.ticks_per_log):
            log = self.log(log_index)
            for part, f in zip(parts, per_log):
                part.append(f(log)[: int(count)])
        self.close()  # a parent process should not hand open files to forked workers
        return tuple(np.concatenate(part) if part else np.zeros(0, dtype=bool) for part in parts)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.to_tensors(self.sample(*self.locate(index)))

    @staticmethod
    def to_tensors(sample: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """A ``sample`` dict as the tensors a ``DataLoader`` batches."""
        out = {}
        for key, value in sample.items():
            if key == "command":
                out[key] = torch.tensor(value, dtype=torch.int64)
            elif isinstance(value, (bool, np.bool_)):
                out[key] = torch.tensor(bool(value))
            else:
                out[key] = torch.from_numpy(np.ascontiguousarray(value))
        return out

    def close(self) -> None:
        """Close the files this process opened."""
        for log in self._logs.values():
            log.close()
        self._logs.clear()

    @property
    def observation_keys(self) -> Sequence[str]:
        keys: list[str] = list(CAMERA_NAMES) if self.renders_cameras else []
        if self.renders_bev:
            keys.append("bev")
        return keys + ["goal", "command", "speed"]


class PoseAugmented(Dataset):
    """Samples ``indices`` of a ``SceneLogDataset``, a share of them seen from a displaced ego pose.

    Behaviour cloning of an expert that keeps to its lane centre never shows how to
    come back from beside it, so a cloned driver that drifts keeps drifting. Here a
    ``fraction`` of the samples whose ego moves at ``min_speed_mps`` or more are
    rendered from a pose shifted sideways by up to ``lateral_m`` and turned by up to
    ``yaw_deg`` (uniform), with labels that lead back onto the logged path, reaching it
    at waypoint ``lead_back`` (``SceneLogDataset.sample(pose_offset=...)``; ChauffeurNet's
    perturbations, LBC's BEV shifts). A standing ego is never displaced: it cannot move sideways.
    A ``speed_dropout`` share of the samples read speed 0 (the labels keep the truth).

    An item is a position ``i`` or an ``(epoch, i)`` pair (``EpochSampler(tag_epoch=True)``):
    its draws come from ``(seed, epoch, i)`` alone, so a sample looks the same whichever
    process renders it and whether or not the run was resumed (a plain position is epoch 0).
    """

    def __init__(self, base: SceneLogDataset, indices: Sequence[int] | None = None, fraction: float = 0.5, lateral_m: float = 1.0,
                 yaw_deg: float = 10.0, min_speed_mps: float = 1.0, seed: int = 0, lead_back: int | None = None, speed_dropout: float = 0.0):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
        if not 0.0 <= speed_dropout <= 1.0:
            raise ValueError(f"speed_dropout must be in [0, 1], got {speed_dropout!r}")
        if lateral_m < 0 or yaw_deg < 0:
            raise ValueError(f"lateral_m and yaw_deg must be >= 0, got {lateral_m!r} and {yaw_deg!r}")
        self.base = base
        self.indices = np.arange(len(base)) if indices is None else np.asarray(indices, dtype=np.int64)
        self.fraction, self.lateral_m, self.yaw_rad = float(fraction), float(lateral_m), math.radians(float(yaw_deg))
        self.min_speed_mps, self.seed, self.lead_back = float(min_speed_mps), int(seed), lead_back
        self.speed_dropout = float(speed_dropout)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, item: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = (int(item[0]), int(item[1])) if isinstance(item, (tuple, list)) else (0, int(item))
        log_index, t = self.base.locate(int(self.indices[index]))
        draw = np.random.default_rng([self.seed, epoch, index]).random(4)
        offset = None
        if self.fraction > 0.0:
            moving = float(self.base.log(log_index).speed(t)[0]) >= self.min_speed_mps
            if moving and draw[0] < self.fraction:
                offset = (self.lateral_m * (2.0 * draw[1] - 1.0), self.yaw_rad * (2.0 * draw[2] - 1.0))
        sample = self.base.sample(log_index, t, pose_offset=offset, lead_back=self.lead_back)
        if draw[3] < self.speed_dropout:
            sample["speed"] = np.zeros_like(sample["speed"])
        return self.base.to_tensors(sample)
