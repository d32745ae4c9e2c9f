"""Shared machinery of the CatUrban environments: world, route, criteria, reward.

Subclasses choose the observation (teacher BEV, student cameras or both); this
module owns everything else so that all ids behave the same.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cat_gym.criteria.route_scorer import RouteScorer
from cat_gym.envs.reward import RoachReward
from cat_gym.envs.scenarios import ScenarioRunner
from cat_gym.envs.settings import EnvSettings, parse_settings
from cat_gym.presets import bev_ego_offset_px
from cat_gym.sensors.bev import BevRenderer
from cat_gym.sensors.bev_layout import ROUTE_MAX_POINTS
from cat_gym.sensors.camera import CAMERA_NAMES, Camera, CameraRenderer, make_rig
from cat_gym.sensors.colorize import colorize_bev
from cat_gym.sensors.weather_look import weather_look
from cat_gym.world.geometry import world_to_ego
from cat_gym.world.routes import GoalPlanner, Route, RouteTracker, training_route
from cat_gym.world.state import DT_S
from cat_gym.world.towns import TOWN_NAMES, load_town
from cat_gym.world.world import World

PEDESTRIANS = {"empty": 0, "regular": 25, "dense": 50}
REGULAR_VEHICLE_FRACTION = 0.5
TRAINING_ROUTES_PER_TOWN = 400
"""Routes drawn when no route is set: training routes 0..399 of the town (8 x 400 = 3,200)."""


def check_action(action) -> tuple[float, float]:
    """``(steer, acceleration)`` clipped to [-1, 1]; ValueError for anything but 2 finite real numbers
    (a wrong shape, NaN or inf, or booleans, complex numbers, strings, objects)."""
    if isinstance(action, np.ndarray) and action.shape == (2,) and action.dtype.kind == "f":
        steer, accel = float(action[0]), float(action[1])
    else:
        if isinstance(action, np.ndarray):
            real = action.dtype.kind in "fiu"
        else:
            real = isinstance(action, (list, tuple)) and all(
                isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_)) for v in action)
        if not real:
            raise ValueError(f"action must be an array of 2 real numbers [steer, acceleration], got {action!r}")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) [steer, acceleration], got shape {a.shape}")
        steer, accel = float(a[0]), float(a[1])
    if not (math.isfinite(steer) and math.isfinite(accel)):
        raise ValueError(f"action must be finite, got {[steer, accel]} (NaN or inf)")
    return min(max(steer, -1.0), 1.0), min(max(accel, -1.0), 1.0)


class CatUrbanEnv(gym.Env):
    """Base class; see ``CatUrbanTeacherEnv`` for the documented interface."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1.0 / DT_S))}
    settings_class = EnvSettings

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is invalid: expected None or one of {self.metadata['render_modes']}")
        self.settings: EnvSettings = parse_settings(kwargs, self.settings_class)
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict(self._observation_spaces())
        self.world: World | None = None
        self.route: Route | None = None
        self._renderers: dict[tuple[str, str], BevRenderer] = {}
        self._cameras_renderer: CameraRenderer | None = None
        self._rig = make_rig(self.settings.camera_size, self.settings.camera_rig)
        self.weather = self.settings.weather
        self._needs_reset = True
        self.reset_profile()

    def reset_profile(self) -> None:
        """Zero the cumulative step-time split (seconds per phase), read by ``cat-gym bench``."""
        self.profile: dict[str, float] = {"world": 0.0, "criteria": 0.0, "bev": 0.0, "cameras": 0.0}

    # -- observation -----------------------------------------------------------------------
    def _observation_spaces(self) -> dict[str, spaces.Space]:
        return {
            "goal": spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32),
            "command": spaces.Discrete(6),
            "speed": spaces.Box(0.0, np.inf, shape=(1,), dtype=np.float32),
        }

    def _bev_renderer(self, channels: str | None = None) -> BevRenderer:
        channels = channels or self.settings.bev_channels
        key = (self.world.town.name, channels)
        if key not in self._renderers:
            s = self.settings
            self._renderers[key] = BevRenderer(self.world.town, size_px=s.bev_size, pixels_per_meter=s.pixels_per_meter,
                                               ego_offset_px=bev_ego_offset_px(s.bev_size), channels=channels)
        return self._renderers[key]

    def _camera_renderer(self) -> CameraRenderer:
        """The camera renderer of the current town (built on first use, kept per town)."""
        town = self.world.town
        if self._cameras_renderer is None or self._cameras_renderer.town is not town:
            if self._cameras_renderer is not None:
                self._cameras_renderer.close()
            s = self.settings
            self._cameras_renderer = CameraRenderer(town, size=s.camera_size, weather=self.weather, rig=s.camera_rig)
        return self._cameras_renderer

    @property
    def cameras(self) -> tuple[Camera, ...]:
        """The camera rig (left, front, right): ``name``, ``intrinsics`` (3x3 K),
        ``extrinsics`` (4x4 ego -> camera; camera x right, y down, z forward) and
        ``project(points_ego)``. Available before ``reset``."""
        return self._rig

    def _render_cameras(self) -> dict[str, np.ndarray]:
        t0 = time.perf_counter()
        images = self._camera_renderer().render(self.world.history)
        self.profile["cameras"] += time.perf_counter() - t0
        return images

    def _route_ahead(self) -> np.ndarray:
        i = self.tracker.index
        return self.route.points[i : i + ROUTE_MAX_POINTS]

    def _observation(self) -> dict[str, Any]:
        return {
            "goal": self._goal_ego,
            "command": int(self._command),
            "speed": np.array([self.world.ego[3]], dtype=np.float32),
        }

    # -- episode -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode. ``options`` may hold ``route`` (a ``Route`` or a training
        route index) and ``town`` to override the settings for this episode only."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"route", "town", "weather", "scenarios"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid options: route, town, weather, scenarios")
        self.set_weather(options.get("weather", self.settings.weather))
        s = self.settings
        rng = self.np_random
        route = options.get("route", s.route)
        town_name = options.get("town", s.town)
        if isinstance(route, Route):
            town_name = route.town
        if town_name is None:
            town_name = TOWN_NAMES[int(rng.integers(len(TOWN_NAMES)))]
        if town_name not in TOWN_NAMES:
            raise ValueError(f"unknown town {town_name!r}; valid towns: {', '.join(TOWN_NAMES)}")
        town = load_town(town_name)
        if self.world is None or self.world.town.name != town_name:
            self.world = World(town)
        if route is None:
            route = int(rng.integers(TRAINING_ROUTES_PER_TOWN))
        if isinstance(route, Route):
            self.route = route
            self.route_name = f"{town_name}/custom"
        else:
            self.route = training_route(town, int(route), *s.route_length_m)
            self.route_name = f"{town_name}/{int(route)}"
        if s.num_vehicles is not None:
            num_vehicles = s.num_vehicles
        elif s.traffic == "dense":
            num_vehicles = None
        elif s.traffic == "regular":
            num_vehicles = int(REGULAR_VEHICLE_FRACTION * len(town.spawn_lane))
        else:
            num_vehicles = 0
        num_pedestrians = s.num_pedestrians if s.num_pedestrians is not None else PEDESTRIANS[s.traffic]
        start = self.route.points[0]
        self.world.reset(rng, (float(start[0]), float(start[1]), float(self.route.yaw[0])), num_vehicles, num_pedestrians)
        self.world.set_ego_route(0, self.route.lane)
        if not s.sudden_crossings:
            self.world.pedestrians.sudden_crossing_per_s = 0.0
        self.tracker = RouteTracker(self.route)
        self.tracker.update(*self.world.ego[:3])
        self.scenarios = ScenarioRunner(options.get("scenarios", ()), self.route, town)
        self.scorer = RouteScorer(town, self.route.length_m)
        self.goal_planner = GoalPlanner(self.route)
        self.reward_fn = RoachReward(self, s.desired_speed_mps)
        self._update_goal()
        self._needs_reset = False
        self._last_control = {"throttle": 0.0, "steer": 0.0, "brake": 0.0}
        return self._observation(), self._info()

    @property
    def observed_goal(self) -> np.ndarray:
        """The goal of the last observation: (2,) float32, ego frame, with GNSS noise."""
        return self._goal_ego

    @property
    def observed_command(self) -> int:
        """The command of the last observation."""
        return int(self._command)

    def set_weather(self, name: str) -> None:
        """Change the weather x daylight (cameras only) from the next observation on;
        ValueError lists the valid names."""
        weather_look(name)  # validates
        self.weather = name
        if self._cameras_renderer is not None:
            self._cameras_renderer.set_weather(name)

    def _update_goal(self) -> None:
        ego = self.world.ego
        noise = self.np_random.normal(0.0, self.settings.gnss_noise_m, size=2) if self.settings.gnss_noise_m > 0 else np.zeros(2)
        position = ego[:2] + noise
        goal, command = self.goal_planner.step(position)
        self._goal_ego = world_to_ego(goal, position[0], position[1], float(ego[2])).astype(np.float32)
        self._command = command

    def step(self, action):
        if self._needs_reset or self.world is None:
            raise gym.error.ResetNeeded("call reset() before step() (and after an episode ended)")
        steer, accel = check_action(action)
        world = self.world
        prev_front, prev_xy = world.ego_front(), world.ego[:2].copy()
        prev_steer = self._last_control["steer"]
        t0 = time.perf_counter()
        self._last_control = world.tick(float(steer), float(accel))
        t1 = time.perf_counter()
        self.tracker.update(*world.ego[:3])
        if self.scenarios.active:
            self.scenarios.update(world, self.tracker)
        new = self.scorer.update(world, self.tracker, prev_front, prev_xy)
        self.profile["world"] += t1 - t0
        self.profile["criteria"] += time.perf_counter() - t1
        self._update_goal()
        status = self.scorer.status
        infraction_end = None
        if self.settings.terminate_on_infraction and any(r["kind"] in ("vehicle", "pedestrian", "layout", "red_light") for r in new):
            infraction_end = "collision" if any(r["kind"] != "red_light" for r in new) else "red_light"
        terminated = status is not None or infraction_end is not None
        reward = self.reward_fn(float(steer), prev_steer, terminated, infraction_end)
        obs = self._observation()
        info = self._info()
        if terminated:
            self._needs_reset = True
            # an RL-style infraction ending is no leaderboard status: it is recorded as failed
            info["score"] = self.score_record(status or "failed")
        return obs, float(reward), bool(terminated), False, info

    def score_record(self, status: str | None = None, repetition: int = 0) -> dict:
        """The leaderboard score record of the route so far (``status`` overrides)."""
        return self.scorer.record(self.route_name, self.world.town.name, self.weather, repetition, status)

    def _info(self) -> dict[str, Any]:
        return {
            "route_completion": float(self.scorer.completion.route_completion),
            "infractions": list(self.scorer.infractions),
            "num_vehicles": self.world.traffic.count,
            "num_pedestrians": self.world.pedestrians.count,
            "control": dict(self._last_control),
            "town": self.world.town.name,
            "route_length_m": self.route.length_m,
            "t": self.world.t,
        }

    def render(self):
        """``rgb_array``: the colour BEV (teacher); the student ids put the three camera
        views side by side above it."""
        if self.render_mode != "rgb_array" or self.world is None:
            return None
        bev = colorize_bev(self._bev_renderer("full").render(list(self.world.history), self._route_ahead()))
        if not self.renders_cameras:
            return bev
        images = self._last_images if self._last_images is not None else self._render_cameras()
        strip = np.concatenate([images[name].transpose(1, 2, 0) for name in CAMERA_NAMES], axis=1)
        scale = max(1, int(min(strip.shape[1] // 3, 2 * strip.shape[0]) // bev.shape[0]))
        bev = np.repeat(np.repeat(bev, scale, axis=0), scale, axis=1)
        canvas = np.zeros((strip.shape[0] + bev.shape[0], max(strip.shape[1], bev.shape[1]), 3), np.uint8)
        canvas[: strip.shape[0], : strip.shape[1]] = strip
        left = (canvas.shape[1] - bev.shape[1]) // 2
        canvas[strip.shape[0]:, left : left + bev.shape[1]] = bev
        return canvas

    renders_cameras = False
    """Whether observations (and ``render``) include the cameras; set by the student ids."""
    _last_images: dict | None = None

    def close(self):
        if self._cameras_renderer is not None:
            self._cameras_renderer.close()
            self._cameras_renderer = None
        super().close()
