"""Scene logs: one HDF5 file per driven route (DESIGN section 8).

A scene log stores, per tick, the compact world state (the ``Snapshot`` the env's
sensors render), the inputs of the observation that are not in the snapshot (the
weather, the route tracker's index, the noisy GNSS goal, the command), and the
driver's decision (action, extra labels such as an expert's target speed). The
route is stored once. Observations are rendered from a log at load time
(``cat_gym.data.dataset``): the renderers are pure functions of (town, snapshot
history, route ahead, weather), so a log reproduces the live observations
bit-exactly, at any BEV or camera size and in any weather.

Recording (one log per episode)::

    obs, info = env.reset(seed=0)
    with SceneLogWriter(path, town, env.unwrapped.route, meta=env.unwrapped.settings.as_dict()) as log:
        log.append(env.unwrapped)                  # tick 0, right after reset: no action yet
        while True:
            action = expert.act(env)               # decided at tick t
            obs, reward, terminated, truncated, info = env.step(action)
            log.append(env.unwrapped, action, {"target_speed": expert.target_speed_mps})  # tick t + 1
            if terminated or truncated:
                break

``append`` records the tick the env is at now, so call it right after ``reset`` /
``step`` and before ``set_weather`` (a new weather shows from the next observation
on). The action and labels passed with tick ``t + 1`` were decided at tick ``t``
and are stored as tick ``t``'s: ``action[t]`` is what the driver did seeing
observation ``t`` (the behaviour-cloning target); the last tick has none (NaN).

HDF5 layout (version 1; T ticks, S stop lines, B blocks of a per-actor field)::

    /                   attrs: format, version, town, num_ticks, weather_names (JSON list), meta (JSON)
    /route/points       (R, 2) float64    dense route, world metres (``Route`` fields)
    /route/yaw          (R,) float64
    /route/lane         (R,) int32
    /route/command      (R,) int8
    /route/goal_index   (G,) int64
    /ticks/t            (T,) float64      Snapshot.t
    /ticks/ego          (T, 7) float64    Snapshot.ego
    /ticks/light_state  (T, S) uint8      Snapshot.light_state
    /ticks/ego_control  (T, 3) float64    Snapshot.ego_control (applied in the step that led to tick t)
    /ticks/weather      (T,) uint8        index into the root's weather_names
    /ticks/route_index  (T,) int32        RouteTracker.index (route ahead: points[i : i + 80])
    /ticks/goal         (T, 2) float32    observation "goal" (ego frame, with GNSS noise)
    /ticks/command      (T,) int8         observation "command"
    /ticks/speed        (T,) float32      observation "speed"
    /ticks/action       (T, 2) float32    action decided at tick t (NaN for the last tick)
    /labels/<name>      (T, ...) float32  extra labels decided at tick t (NaN for the last tick)
    /vehicles/<f>       (rows, ...)       Snapshot.vehicle_<f>, same dtype: id, pose, speed, yaw_rate, size, kind
    /vehicles/<f>_block (T,) int32        block of rows holding tick t's vehicle_<f>
    /vehicles/<f>_offset (B + 1,) int64   block b is rows offset[b] : offset[b + 1] of /vehicles/<f>
    /pedestrians/...    the same for Snapshot.pedestrian_<f>: id, pose, speed

Per-actor fields are ragged: the ticks' rows are stored concatenated in blocks, and a
tick whose rows equal the previous tick's bit for bit adds no block (ids, sizes and
kinds usually stay the same for a whole episode; poses change every tick). Every
dataset is chunked along its first axis and compressed (gzip level 4 by default, or
lzf), without the shuffle filter: on these float64 poses and speeds shuffling
compressed worse (about 6.0 against 5.0 KB per dense Town05 tick) and decompressed
slower. Each chunk is written once, whole, so no space is wasted by rewriting.

The file is written under a temporary name in the same folder
(``<name>.<pid>.partial``) and renamed onto its path only when the log closes
without error: an interrupted collection never leaves a half file at ``path``, and a
collector resumes by skipping the routes whose file exists.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from cat_gym.sensors.bev_layout import ROUTE_MAX_POINTS
from cat_gym.world.geometry import ego_to_world, world_to_ego
from cat_gym.world.routes import Route
from cat_gym.world.state import DT_S, Snapshot
from cat_gym.world.world import HISTORY_TICKS

if TYPE_CHECKING:
    from typing_extensions import Self

FORMAT_NAME = "cat-gym scene log"
FORMAT_VERSION = 1
ROUTE_AHEAD_POINTS = ROUTE_MAX_POINTS
"""Dense route points ahead of the tracker's index given to the BEV (as the envs do)."""
WAYPOINT_COUNT = 10
SNAPSHOT_CACHE = 64
"""Snapshots a ``SceneLog`` keeps decoded."""
SNAPSHOT_READ_AHEAD = 32
"""Ticks read at once when a history needs a tick that is not decoded yet."""
WAYPOINT_SPACING_TICKS = 2.5
"""Waypoint labels: 10 points 0.25 s apart (2.5 ticks of 0.1 s), DESIGN section 5."""
TICK_CHUNK_ROWS = 256
"""Chunk length of the per-tick datasets (ticks)."""
ACTOR_CHUNK_ROWS = 1024
"""Chunk length of the concatenated actor datasets (rows; about 4 dense Town05 ticks, so that reading
one tick's 1.5 s history decompresses little more than the history itself)."""

_CHUNKS_PER_WRITE = 16
"""The writer hands HDF5 this many whole chunks at a time (each write call has a fixed cost)."""
READ_CHUNK_CACHE_BYTES = 1 << 20
"""HDF5 chunk cache of each dataset of an open log (a few actor chunks: reading ticks in order decompresses each chunk once)."""

_ACTOR_GROUPS = {"vehicle_": "vehicles", "pedestrian_": "pedestrians"}
"""Snapshot fields with these prefixes are per-actor (ragged) and stored concatenated."""
PLAN_LABEL = "expert_waypoints"
"""Extra label (10, 2) of a log whose driver was not the expert (``cat-gym collect --label expert``,
DAgger): the expert's plan decided at the tick, waypoints in the ego frame 0.25 s apart on the
route (``policies.expert_plan``). Where a log carries it, it is the log's waypoint label
(``SceneLog.waypoints``) instead of the ego's own future."""
DROVE_LABEL = "expert_drove"
"""Extra label () of such a log: 1 where the expert's action was applied, 0 where the agent's was."""
DRIVER_LABELS = (PLAN_LABEL, DROVE_LABEL)
"""Labels that say who drove and what the expert planned: a dataset may mix logs with and without them."""
RESERVED_LABEL_NAMES = ("bev", "rgb_left", "rgb_front", "rgb_right", "goal", "command", "speed", "waypoints", "waypoints_valid", "action",
                        "previous_action", "future_actions", "control")
"""Keys of a dataset sample that extra labels must not take."""
_ROUTE_FIELDS = {"points": np.float64, "yaw": np.float64, "lane": np.int32, "command": np.int8, "goal_index": np.int64}


def _snapshot_layout() -> tuple[list[str], dict[str, tuple[str, str]]]:
    """Per-tick Snapshot fields (``t`` excluded) and per-actor fields ``name -> (group, column)``."""
    per_tick, per_actor = [], {}
    for f in fields(Snapshot):
        if f.name == "t":
            continue
        for prefix, group in _ACTOR_GROUPS.items():
            if f.name.startswith(prefix):
                per_actor[f.name] = (group, f.name[len(prefix):])
                break
        else:
            per_tick.append(f.name)
    return per_tick, per_actor


_TICK_FIELDS, _ACTOR_FIELDS = _snapshot_layout()
_GROUP_FIELDS = {group: [name for name, (g, _) in _ACTOR_FIELDS.items() if g == group] for group in _ACTOR_GROUPS.values()}


def _observed_goal_command(env) -> tuple[np.ndarray, int]:
    """The goal (2,) float32 and command the env's latest observation carries."""
    try:
        return np.asarray(env.observed_goal, dtype=np.float32), int(env.observed_command)
    except AttributeError as exc:
        raise TypeError(f"expected a reset CatUrban env (its .unwrapped), got {type(env).__name__}") from exc


class _Column:
    """One appendable HDF5 dataset, written in whole chunks so that each chunk is
    compressed and stored exactly once (the last, partial one on ``flush``)."""

    def __init__(self, group: h5py.Group, name: str, dtype: np.dtype, tail: tuple[int, ...], chunk_rows: int, filters: dict):
        self.dtype = np.dtype(dtype)
        self.tail = tuple(tail)
        self.chunk_rows = int(chunk_rows)
        self.dataset = group.create_dataset(name, shape=(0,) + self.tail, maxshape=(None,) + self.tail, dtype=self.dtype,
                                            chunks=(self.chunk_rows,) + self.tail, **filters)
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0

    def append(self, rows: np.ndarray) -> None:
        """Append rows ``(k, *tail)``."""
        self._pending.append(rows)
        self._pending_rows += rows.shape[0]
        if self._pending_rows >= self.chunk_rows * _CHUNKS_PER_WRITE:
            self._write(whole_chunks_only=True)

    def flush(self) -> None:
        self._write(whole_chunks_only=False)

    def _write(self, whole_chunks_only: bool) -> None:
        if not self._pending_rows:
            return
        data = np.concatenate(self._pending, axis=0) if len(self._pending) > 1 else self._pending[0]
        count = (self._pending_rows // self.chunk_rows) * self.chunk_rows if whole_chunks_only else self._pending_rows
        start = self.dataset.shape[0]
        self.dataset.resize(start + count, axis=0)
        self.dataset[start : start + count] = data[:count]
        rest = data[count:]
        self._pending = [rest] if len(rest) else []
        self._pending_rows = len(rest)


@dataclass
class _Run:
    """The last block of a per-actor field being written."""

    data: bytes
    """Its rows, as bytes (compared with the next tick's)."""
    shape: tuple[int, ...]
    dtype: np.dtype
    block: int
    """Its index."""
    rows_stored: int
    """Rows of this field stored so far, its rows included."""


class SceneLogWriter:
    """Writes the scene log of one episode (see the module docstring for the layout).

    Args:
        path: the ``.h5`` file to create (its folder is created if needed); an
            existing file there is replaced when the log closes.
        town: the town's name (``Town01`` ... ``Town08``).
        route: the episode's ``Route`` (stored once).
        meta: JSON-serialisable settings of the collection (the env's settings, the
            expert, the seed...), stored as the root attribute ``meta``.
        compression: ``"gzip"`` (default, with ``compression_level``) or ``"lzf"``
            (about 20 % larger files).

    Use it as a context manager: leaving the ``with`` block normally renames the
    temporary file onto ``path``; an exception (``KeyboardInterrupt`` included)
    deletes it. ``close()`` and ``discard()`` do the same explicitly.
    """

    def __init__(self, path: str | os.PathLike, town: str, route: Route, meta: Mapping[str, Any] | None = None,
                 compression: str = "gzip", compression_level: int = 4):
        if not isinstance(route, Route):
            raise TypeError(f"route must be a cat_gym.world.routes.Route, got {type(route).__name__}")
        if route.town != town:
            raise ValueError(f"the route is in {route.town}, not in town={town!r}")
        if compression not in ("gzip", "lzf"):
            raise ValueError(f"compression must be 'gzip' or 'lzf', got {compression!r}")
        try:
            meta_json = json.dumps(dict(meta or {}), sort_keys=True)
        except TypeError as exc:
            raise ValueError(f"meta must be JSON-serialisable (numbers, strings, lists, dicts): {exc}") from exc
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp_path = self.path.with_name(f"{self.path.name}.{os.getpid()}.partial")
        self.town = town
        self.route = route
        self.num_ticks = 0
        self._filters: dict[str, Any] = {"compression": compression}
        if compression == "gzip":
            self._filters["compression_opts"] = int(compression_level)
        self._weather_names: list[str] = []
        self._label_shapes: dict[str, tuple[int, ...]] | None = None
        self._columns: dict[tuple[str, str], _Column] = {}
        self._runs: dict[str, _Run] = {}
        # the HDF5 1.10+ format: its chunk indexes and object headers take far less space per dataset
        self._file: h5py.File | None = h5py.File(self.tmp_path, "w", libver="latest")
        try:
            f = self._file
            f.attrs["format"] = FORMAT_NAME
            f.attrs["version"] = FORMAT_VERSION
            f.attrs["town"] = town
            f.attrs["meta"] = meta_json
            group = f.create_group("route")
            for name, dtype in _ROUTE_FIELDS.items():
                group.create_dataset(name, data=np.asarray(getattr(route, name), dtype=dtype), **self._filters)
            for name in ("ticks", "vehicles", "pedestrians", "labels"):
                f.create_group(name)
        except BaseException:
            self.discard()
            raise

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._file is None:  # closed or discarded inside the block
            return
        if exc_type is None:
            self.close()
        else:
            self.discard()

    @property
    def closed(self) -> bool:
        return self._file is None

    # -- recording ----------------------------------------------------------------------------
    def _check_rows(self, group: str, name: str, rows: np.ndarray) -> None:
        """ValueError unless ``rows`` fit the dataset ``group/name`` (if it exists yet)."""
        column = self._columns.get((group, name))
        if column is not None and (rows.dtype != column.dtype or rows.shape[1:] != column.tail):
            raise ValueError(f"{group}/{name}: expected {column.dtype} rows of shape {column.tail} as in the first tick, "
                             f"got {rows.dtype} {rows.shape[1:]}")

    def _append_rows(self, group: str, name: str, rows: np.ndarray, chunk_rows: int = TICK_CHUNK_ROWS) -> None:
        """Append rows ``(k, ...)`` to the dataset ``group/name``, created on first use with their dtype and shape."""
        column = self._columns.get((group, name))
        if column is None:
            column = _Column(self._file[group], name, rows.dtype, rows.shape[1:], chunk_rows, self._filters)
            self._columns[(group, name)] = column
        column.append(rows)

    def append(self, env, action: np.ndarray | None = None, labels: Mapping[str, Any] | None = None) -> None:
        """Record the tick ``env`` is at now (call once after ``reset``, then once after every ``step``).

        Args:
            env: the unwrapped CatUrban env (``env.unwrapped``; a wrapper is unwrapped here).
            action: the action given to the ``step`` that led to this tick; None for
                tick 0 (right after ``reset``), required afterwards. Stored as the
                previous tick's decision.
            labels: extra labels decided with that action (name -> number or array of
                a fixed shape), stored as float32 under ``/labels``; the same names
                from the first step on, or None throughout.

        Everything is checked before anything is written: a ValueError leaves the log
        as it was, and the call can be repeated with good arguments.
        """
        if self._file is None:
            raise ValueError("this scene log is closed")
        env = getattr(env, "unwrapped", env)
        world = getattr(env, "world", None)
        if world is None or not len(world.history):
            raise ValueError("the env has no world state yet: call env.reset() before append()")
        if world.town.name != self.town:
            raise ValueError(f"the env drives in {world.town.name}, this log is for {self.town}")
        snap = world.history[-1]
        tick = self.num_ticks
        if round(snap.t / DT_S) != tick:
            raise ValueError(f"expected tick {tick} (t = {tick * DT_S:.1f} s), the env is at t = {snap.t:.1f} s: append once after reset "
                             "and once after every step (one log per episode)")
        if tick == 0:
            if action is not None or labels is not None:
                raise ValueError("tick 0 (right after reset) has no action or labels: call append(env) without them")
            if env.route is not self.route and not np.array_equal(env.route.points, self.route.points):
                raise ValueError("the env drives another route than the one this log was opened with")
        elif action is None:
            raise ValueError(f"tick {tick} follows a step: pass the action given to env.step (and the labels, if any)")

        arrays = snap.to_arrays()
        goal, command = _observed_goal_command(env)
        weather_names = self._weather_names + ([env.weather] if env.weather not in self._weather_names else [])
        if len(weather_names) > 255:
            raise ValueError("more than 255 different weathers in one log")
        ticks = {"t": np.array([snap.t], dtype=np.float64)}
        ticks.update((name, arrays[name][None]) for name in _TICK_FIELDS)
        ticks["weather"] = np.array([weather_names.index(env.weather)], dtype=np.uint8)
        ticks["route_index"] = np.array([env.tracker.index], dtype=np.int32)
        ticks["goal"] = goal[None]
        ticks["command"] = np.array([command], dtype=np.int8)
        ticks["speed"] = np.array([world.ego[3]], dtype=np.float32)
        label_rows: dict[str, np.ndarray] = {}
        if tick > 0:
            ticks["action"], label_rows = self._decision_rows(action, labels)
        for name, rows in ticks.items():
            self._check_rows("ticks", name, rows)
        for name, rows in label_rows.items():
            self._check_rows("labels", name, rows)
        for group, names in _GROUP_FIELDS.items():
            counts = {name: arrays[name].shape[0] for name in names}
            if len(set(counts.values())) > 1:
                raise ValueError(f"the snapshot's {group} arrays differ in length: {counts}")
            for name in names:
                self._check_rows(*_ACTOR_FIELDS[name], arrays[name])

        self._weather_names = weather_names
        if tick > 0 and self._label_shapes is None:
            self._label_shapes = {name: rows.shape[1:] for name, rows in label_rows.items()}
        for name, rows in ticks.items():
            self._append_rows("ticks", name, rows)
        for name, rows in label_rows.items():
            self._append_rows("labels", name, rows)
        for name in _ACTOR_FIELDS:
            self._append_actor_rows(name, arrays[name])
        self.num_ticks += 1

    def _append_actor_rows(self, name: str, rows: np.ndarray) -> None:
        """Tick rows of a per-actor field: a new block only where they differ (bit for bit) from the previous tick's."""
        group, column = _ACTOR_FIELDS[name]
        data = rows.tobytes()
        run = self._runs.get(name)
        if run is None or data != run.data or rows.shape != run.shape or rows.dtype != run.dtype:
            if run is None:
                self._append_rows(group, f"{column}_offset", np.zeros(1, np.int64))
                run = _Run(data, rows.shape, rows.dtype, -1, 0)
                self._runs[name] = run
            run.data, run.shape, run.dtype = data, rows.shape, rows.dtype
            run.block += 1
            run.rows_stored += rows.shape[0]
            # a read-only array over the bytes taken now: later changes to the world's arrays cannot reach the file
            self._append_rows(group, column, np.frombuffer(data, rows.dtype).reshape(rows.shape), ACTOR_CHUNK_ROWS)
            self._append_rows(group, f"{column}_offset", np.array([run.rows_stored], np.int64))
        self._append_rows(group, f"{column}_block", np.array([run.block], np.int32))

    def _decision_rows(self, action: Any, labels: Mapping[str, Any] | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The (1, 2) action row and (1, ...) label rows of the previous tick, checked."""
        try:
            a = np.asarray(action, dtype=np.float32).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be [steer, acceleration], got {action!r}") from exc
        if a.shape != (2,):
            raise ValueError(f"action must be [steer, acceleration], got shape {np.shape(action)}")
        rows = {}
        for name, value in (labels or {}).items():
            if not isinstance(name, str) or not name or "/" in name or name in RESERVED_LABEL_NAMES:
                raise ValueError(f"label names must be non-empty strings without '/', other than {RESERVED_LABEL_NAMES}; got {name!r}")
            try:
                rows[name] = np.asarray(value, dtype=np.float32)[None]
            except (TypeError, ValueError) as exc:
                raise ValueError(f"label {name!r} must be a number or an array of numbers, got {value!r}") from exc
        if self._label_shapes is not None and {n: r.shape[1:] for n, r in rows.items()} != self._label_shapes:
            raise ValueError(f"labels must keep the names and shapes of the first step {self._label_shapes}, "
                             f"got {({n: r.shape[1:] for n, r in rows.items()})}")
        return a[None], rows

    # -- finishing ----------------------------------------------------------------------------
    def close(self) -> Path:
        """Finish the file and rename it onto ``path``; returns ``path``."""
        if self._file is None:
            raise ValueError("this scene log is already closed or discarded")
        try:
            if self.num_ticks == 0:
                raise ValueError(f"no tick was appended to the scene log {self.path}: nothing written")
            f = self._file
            # the last tick's decision is unknown (the episode ended there)
            self._append_rows("ticks", "action", np.full((1, 2), np.nan, np.float32))
            for name, shape in (self._label_shapes or {}).items():
                self._append_rows("labels", name, np.full((1,) + shape, np.nan, np.float32))
            for column in self._columns.values():
                column.flush()
            f.attrs["num_ticks"] = self.num_ticks
            f.attrs["weather_names"] = json.dumps(self._weather_names)
            f.close()
            self._file = None
            os.replace(self.tmp_path, self.path)
        except BaseException:
            self.discard()
            raise
        return self.path

    def discard(self) -> None:
        """Abort: close and delete the temporary file; nothing appears at ``path``."""
        f, self._file = self._file, None
        if f is not None:
            with contextlib.suppress(Exception):  # the file is deleted anyway
                f.close()
        with contextlib.suppress(FileNotFoundError):
            os.remove(self.tmp_path)

    def __del__(self):
        # a writer dropped without close (e.g. a crash outside a with block) leaves no partial file
        if getattr(self, "_file", None) is not None:
            with contextlib.suppress(Exception):
                self.discard()


class SceneLog:
    """Reads a scene log (see the module docstring for the layout).

    The per-tick arrays are read into memory when the log opens; the actor arrays
    are read from the file tick by tick (``snapshot``, ``history``), or, with
    ``in_memory``, whole when it opens, and the file is closed at once: random ticks
    then cost array slices instead of HDF5 reads (about 0.1 ms each, several per tick),
    for about 4 times the log's size on disk in memory. Tick ``t`` is an index
    ``0 <= t < len(log)``.
    """

    def __init__(self, path: str | os.PathLike, in_memory: bool = False):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no scene log at {self.path}")
        self.in_memory = bool(in_memory)
        self._file = h5py.File(self.path, "r", rdcc_nbytes=READ_CHUNK_CACHE_BYTES)
        try:
            self._load()
        except BaseException:
            self._file.close()
            raise
        if self.in_memory:
            self._file.close()

    def _load(self) -> None:
        f = self._file
        if f.attrs.get("format") != FORMAT_NAME:
            raise ValueError(f"{self.path} is not a cat-gym scene log")
        version = int(f.attrs["version"])
        if version != FORMAT_VERSION:
            raise ValueError(f"{self.path}: scene log version {version}, this cat-gym reads version {FORMAT_VERSION}")
        self.town: str = str(f.attrs["town"])
        self.meta: dict = json.loads(f.attrs["meta"])
        self.weather_names: list[str] = json.loads(f.attrs["weather_names"])
        self.num_ticks = int(f.attrs["num_ticks"])
        self.route = Route(town=self.town, **{name: f["route"][name][()] for name in _ROUTE_FIELDS})
        ticks = f["ticks"]
        self._ticks = {name: ticks[name][()] for name in ticks}
        self._snapshot_cache: OrderedDict[int, Snapshot] = OrderedDict()
        self._labels = {name: f["labels"][name][()] for name in f["labels"]}
        self._actors = {name: (f[group][column][()] if self.in_memory else f[group][column]) for name, (group, column) in _ACTOR_FIELDS.items()}
        self._blocks = {name: f[group][f"{column}_block"][()] for name, (group, column) in _ACTOR_FIELDS.items()}
        self._block_offsets = {name: f[group][f"{column}_offset"][()] for name, (group, column) in _ACTOR_FIELDS.items()}
        self.ego: np.ndarray = self._ticks["ego"]
        """(T, 7) float64 ego states of all ticks (``Snapshot.ego``)."""

    # -- file -------------------------------------------------------------------------------
    def close(self) -> None:
        if not self.in_memory:
            self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return self.num_ticks

    def __repr__(self) -> str:
        return f"SceneLog({str(self.path)!r}, town={self.town!r}, ticks={self.num_ticks})"

    def _check(self, t: int) -> int:
        t = int(t)
        if not 0 <= t < self.num_ticks:
            raise IndexError(f"tick {t} is out of range: this log has ticks 0..{self.num_ticks - 1}")
        return t

    # -- world state --------------------------------------------------------------------------
    def snapshots(self, start: int, stop: int) -> list[Snapshot]:
        """Snapshots of ticks ``start .. stop - 1`` (one read per actor array)."""
        if stop <= start:
            raise IndexError(f"empty tick range {start}..{stop - 1}")
        start, last = self._check(start), self._check(stop - 1)
        ticks = range(start, last + 1)
        # per actor field, the rows of each tick: views of one read covering the blocks of these ticks
        columns: dict[str, list[np.ndarray]] = {}
        for name, dataset in self._actors.items():
            blocks, offsets = self._blocks[name][start : last + 1], self._block_offsets[name]
            lo, hi = int(offsets[blocks[0]]), int(offsets[blocks[-1] + 1])
            data = dataset[lo:hi]
            bounds = (offsets[blocks[0] : blocks[-1] + 2] - lo).tolist()
            first = int(blocks[0])
            columns[name] = [data[bounds[b - first] : bounds[b - first + 1]] for b in blocks.tolist()]
        times = self._ticks["t"]
        out = []
        for k, t in enumerate(ticks):
            values = {name: self._ticks[name][t].copy() for name in _TICK_FIELDS}
            for name, per_tick in columns.items():
                values[name] = per_tick[k]
            out.append(Snapshot(t=float(times[t]), **values))
        return out

    def snapshot(self, t: int) -> Snapshot:
        """The world state of tick ``t``, equal (values and dtypes) to the live one."""
        t = self._check(t)
        return self.snapshots(t, t + 1)[0]

    def history(self, t: int) -> list[Snapshot]:
        """Snapshots of ticks ``max(0, t - 15) .. t``, oldest first: the live env's
        ``world.history`` at tick ``t``.

        The last ``SNAPSHOT_CACHE`` snapshots read are kept, so reading the ticks of a
        log in order decodes each tick once instead of 16 times."""
        t = self._check(t)
        first = max(0, t - HISTORY_TICKS + 1)
        cache = self._snapshot_cache
        missing = [k for k in range(first, t + 1) if k not in cache]
        if missing:
            # read ahead: h5py costs about 0.1 ms a read whatever its size, so in-order
            # reading pays it once per SNAPSHOT_READ_AHEAD ticks
            stop = min(self.num_ticks, max(missing[-1] + 1, missing[0] + SNAPSHOT_READ_AHEAD))
            for k, snap in zip(range(missing[0], stop), self.snapshots(missing[0], stop)):
                cache[k] = snap
                cache.move_to_end(k)  # a key read again keeps its old place unless moved
        # the ticks asked for are the newest before anything is evicted (random access
        # reads ranges that overlap older cached ones)
        for k in range(first, t + 1):
            cache.move_to_end(k)
        while len(cache) > SNAPSHOT_CACHE:
            cache.popitem(last=False)
        return [cache[k] for k in range(first, t + 1)]

    # -- observation inputs -------------------------------------------------------------------
    def route_index(self, t: int) -> int:
        """The route tracker's index at tick ``t``."""
        return int(self._ticks["route_index"][self._check(t)])

    def route_ahead(self, t: int) -> np.ndarray:
        """(K <= 80, 2) float64 dense route points ahead of the ego at tick ``t`` (the BEV's route)."""
        i = self.route_index(t)
        return self.route.points[i : i + ROUTE_AHEAD_POINTS]

    def weather(self, t: int) -> str:
        """The weather the cameras showed at tick ``t``."""
        return self.weather_names[int(self._ticks["weather"][self._check(t)])]

    def goal(self, t: int) -> np.ndarray:
        """(2,) float32 observation ``goal`` of tick ``t`` (ego frame, metres, GNSS noise included)."""
        return self._ticks["goal"][self._check(t)].copy()

    def command(self, t: int) -> int:
        """Observation ``command`` of tick ``t``."""
        return int(self._ticks["command"][self._check(t)])

    def speed(self, t: int) -> np.ndarray:
        """(1,) float32 observation ``speed`` of tick ``t``, m/s."""
        t = self._check(t)
        return self._ticks["speed"][t : t + 1].copy()

    # -- labels ------------------------------------------------------------------------------
    def action(self, t: int) -> np.ndarray:
        """(2,) float32 ``[steer, acceleration]`` the driver chose at tick ``t`` (NaN at the last tick)."""
        return self._ticks["action"][self._check(t)].copy()

    def control(self, t: int) -> np.ndarray:
        """(3,) float32 ``[throttle, steer, brake]`` applied for the action of tick ``t``
        (the next tick's ``ego_control``; NaN at the last tick)."""
        t = self._check(t)
        if t + 1 >= self.num_ticks:
            return np.full(3, np.nan, np.float32)
        return self._ticks["ego_control"][t + 1].astype(np.float32)

    @property
    def label_names(self) -> tuple[str, ...]:
        return tuple(self._labels)

    def labels(self, t: int) -> dict[str, np.ndarray]:
        """Extra labels decided at tick ``t`` (float32 arrays; NaN at the last tick)."""
        t = self._check(t)
        return {name: values[t].copy() for name, values in self._labels.items()}

    @property
    def has_plan(self) -> bool:
        """Whether the waypoint labels are the expert's plan (``PLAN_LABEL``) rather than the ego's own future."""
        return PLAN_LABEL in self._labels

    def valid_waypoints(self, t: int, num: int = WAYPOINT_COUNT, spacing_ticks: float = WAYPOINT_SPACING_TICKS) -> bool:
        """Whether ``waypoints(t)`` is a whole label: the log holds its whole future (2.5 s by
        default), or, for a log with the expert's plan, the plan was decided at ``t`` (not the last tick)."""
        t = self._check(t)
        if self.has_plan and self._uses_plan(num, spacing_ticks):
            return bool(np.isfinite(self._labels[PLAN_LABEL][t]).all())
        return t + num * spacing_ticks <= self.num_ticks - 1

    @staticmethod
    def _uses_plan(num: int, spacing_ticks: float) -> bool:
        return num == WAYPOINT_COUNT and spacing_ticks == WAYPOINT_SPACING_TICKS

    def waypoints(self, t: int, num: int = WAYPOINT_COUNT, spacing_ticks: float = WAYPOINT_SPACING_TICKS,
                  from_pose: tuple[float, float, float] | None = None, lead_back: int | None = None, own: bool = False) -> np.ndarray:
        """(num, 2) float32 waypoint labels of tick ``t`` in its ego frame (x forward, y left),
        ``spacing_ticks`` apart (k = 1..num; 0.25 s .. 2.5 s by default).

        The label is the ego's own future positions, interpolated linearly between logged
        ticks and held at the last logged position past the end of the log
        (``valid_waypoints`` tells); in a log with the expert's plan (``has_plan``, at the
        default ``num`` and spacing, unless ``own``) it is that plan, the expert's decision
        for a car where the ego was, whoever drove.

        ``from_pose`` (world x, y, yaw): the labels of an ego displaced there at tick ``t``
        (pose augmentation): the label path shifted by the displacement, the shift fading
        linearly to none at waypoint ``lead_back`` (None: the last) and none after it, in
        the displaced ego's frame, so the labels lead back onto the label path.
        """
        if lead_back is None:
            lead_back = num
        if isinstance(lead_back, bool) or not isinstance(lead_back, (int, np.integer)) or not 1 <= lead_back <= num:
            raise ValueError(f"lead_back={lead_back!r} is invalid: expected a waypoint number in 1..{num}")
        t = self._check(t)
        x, y, yaw = (float(v) for v in self.ego_pose(t))
        if self.has_plan and not own and self._uses_plan(num, spacing_ticks):
            points = ego_to_world(self._labels[PLAN_LABEL][t].astype(np.float64), x, y, yaw)
        else:
            last = self.num_ticks - 1
            times = np.minimum(t + spacing_ticks * np.arange(1, num + 1), last)
            i0 = np.floor(times).astype(np.int64)
            i1 = np.minimum(i0 + 1, last)
            w = (times - i0)[:, None]
            xy = self.ego[:, :2]
            points = (1.0 - w) * xy[i0] + w * xy[i1]
        if from_pose is not None:
            fade = np.maximum(1.0 - np.arange(1, num + 1, dtype=np.float64)[:, None] / lead_back, 0.0)
            points = points + fade * np.array([from_pose[0] - x, from_pose[1] - y])
            x, y, yaw = (float(v) for v in from_pose)
        return world_to_ego(points, x, y, yaw).astype(np.float32)

    def ego_pose(self, t: int) -> np.ndarray:
        """(3,) float64 world ``[x, y, yaw]`` of the ego at tick ``t``."""
        return self.ego[self._check(t), :3].astype(np.float64)

    def _over_future(self, num: int, spacing_ticks: float, test) -> np.ndarray:
        """(ticks,) bool: ``test(ahead, m)`` for the first ``m`` ticks, those with a logged
        future ``ahead`` ticks on (the last waypoint's time); False for the rest."""
        n = self.num_ticks
        ahead = int(np.ceil(num * spacing_ticks))
        out = np.zeros(n, dtype=bool)
        if n > ahead:
            out[: n - ahead] = test(ahead, n - ahead)
        return out

    def stationary(self, num: int = WAYPOINT_COUNT, spacing_ticks: float = WAYPOINT_SPACING_TICKS, speed_mps: float = 0.1,
                   moved_m: float = 0.5) -> np.ndarray:
        """(ticks,) bool: the ego stands (speed under ``speed_mps``) and its label keeps it within
        ``moved_m`` of its place at the last waypoint (2.5 s on): the waits at lights and in
        queues, whose labels are all zero. Ticks without a whole label are False."""
        speed = np.asarray(self._ticks["speed"])
        if self.has_plan and self._uses_plan(num, spacing_ticks):
            plan = self._labels[PLAN_LABEL]
            with np.errstate(invalid="ignore"):
                return (speed < speed_mps) & (np.hypot(plan[:, -1, 0], plan[:, -1, 1]) < moved_m)
        xy = self.ego[:, :2]

        def test(ahead: int, m: int) -> np.ndarray:
            moved = np.hypot(*(xy[ahead:] - xy[:m]).T)
            return (speed[:m] < speed_mps) & (moved < moved_m)

        return self._over_future(num, spacing_ticks, test)

    def turning(self, num: int = WAYPOINT_COUNT, spacing_ticks: float = WAYPOINT_SPACING_TICKS, lateral_m: float = 2.0) -> np.ndarray:
        """(ticks,) bool: the label's last waypoint (2.5 s on) lies more than ``lateral_m``
        sideways of where the ego points now: the turns and sharp curves, whose labels bend.
        Ticks without a whole label are False."""
        if self.has_plan and self._uses_plan(num, spacing_ticks):
            with np.errstate(invalid="ignore"):
                return np.abs(self._labels[PLAN_LABEL][:, -1, 1]) > lateral_m
        pose = self.ego[:, :3].astype(np.float64)

        def test(ahead: int, m: int) -> np.ndarray:
            return np.abs(world_to_ego(pose[ahead:, :2], pose[:m, 0], pose[:m, 1], pose[:m, 2])[:, 1]) > lateral_m

        return self._over_future(num, spacing_ticks, test)

    @property
    def duration_s(self) -> float:
        return float(max(self.num_ticks - 1, 0) * DT_S)

    @property
    def driven_m(self) -> float:
        """Length of the ego's logged path, metres."""
        steps = np.diff(self.ego[:, :2], axis=0)
        return float(np.hypot(steps[:, 0], steps[:, 1]).sum()) if len(steps) else 0.0


def log_bytes_per_tick(path: str | os.PathLike) -> float:
    """Size of a scene log on disk divided by its ticks."""
    with h5py.File(path, "r") as f:
        ticks = int(f.attrs["num_ticks"])
    return os.path.getsize(path) / max(ticks, 1)
