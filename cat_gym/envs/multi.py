"""``CatUrbanMulti-v0``: several learning egos in one town (PettingZoo ``ParallelEnv``)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from cat_gym.criteria.route_scorer import RouteScorer
from cat_gym.envs.reward import RoachReward
from cat_gym.envs.settings import EnvSettings, parse_settings
from cat_gym.presets import bev_ego_offset_px
from cat_gym.envs.urban import PEDESTRIANS, REGULAR_VEHICLE_FRACTION, TRAINING_ROUTES_PER_TOWN, check_action
from cat_gym.sensors.bev import BevRenderer
from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS
from cat_gym.sensors.colorize import colorize_bev
from cat_gym.world.geometry import world_to_ego
from cat_gym.world.routes import GoalPlanner, Route, RouteTracker, training_route
from cat_gym.world.state import DT_S, TownMap
from cat_gym.world.towns import TOWN_NAMES, load_town
from cat_gym.world.world import EgoView, World

MULTI_ENV_ID = "CatUrbanMulti-v0"
OBSERVATION_MODES = ("teacher", "student", "both")
MAX_AGENTS = 16
MIN_START_SEPARATION_M = 12.0
"""Drawn routes of different egos start at least this far apart (an ego is 4.9 m long)."""
ROUTE_AHEAD_POINTS = 80
"""Dense route points (1 m apart) drawn into the BEV, as in the single-agent envs."""
RESET_OPTIONS = ("routes", "town", "weather")


@dataclass(frozen=True)
class MultiEnvSettings(EnvSettings):
    """The single-agent settings (``EnvSettings``) plus the multi-agent ones.

    ``route``, when set, is the training route of ``ego_0``; the other egos' routes
    are drawn from the seed.
    """

    num_agents: int = 2
    """Learning egos, named ego_0, ego_1, ... (1 to 16)."""
    observation: str = "teacher"
    """teacher (bev, goal, command, speed), student (rgb_left, rgb_front, rgb_right, goal, command, speed) or both."""
    max_steps: int = 20_000
    """Ticks after which every ego still driving is truncated (a safety cap, as the single envs' max_episode_steps)."""

    def __post_init__(self) -> None:
        def bad(name: str, expected: str):
            raise ValueError(f"setting {name}={getattr(self, name)!r} is invalid: expected {expected}")

        if isinstance(self.num_agents, bool) or not isinstance(self.num_agents, int) or not 1 <= self.num_agents <= MAX_AGENTS:
            bad("num_agents", f"an integer in [1, {MAX_AGENTS}]")
        if self.observation not in OBSERVATION_MODES:
            bad("observation", f"one of {OBSERVATION_MODES}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            bad("max_steps", "an integer >= 1")


def _check_action(action: Any) -> tuple[float, float]:
    """``(steer, acceleration)`` clipped to [-1, 1]; ValueError for a wrong shape, NaN or inf
    (the single-agent envs' rule, ``urban.check_action``)."""
    return check_action(action)


@dataclass
class AgentState:
    """One agent's episode: its ego's view of the world, route, criteria, goal and reward.

    It offers what single-agent code reads from an unwrapped env (``world``,
    ``route``, ``tracker``, ``scorer``, ``unwrapped``), with ``world`` this ego's
    ``EgoView``: ``RoachReward`` and privileged policies such as ``RouteFollower``
    drive one ego through it (``policy.act(env.agent_state("ego_1"))``).
    """

    name: str
    index: int
    world: EgoView
    route: Route
    route_name: str
    tracker: RouteTracker
    scorer: RouteScorer
    goal_planner: GoalPlanner
    reward_fn: RoachReward | None = None
    goal_ego: np.ndarray = field(default_factory=lambda: np.zeros(2, np.float32))
    command: int = 3
    last_control: dict[str, float] = field(default_factory=lambda: {"throttle": 0.0, "steer": 0.0, "brake": 0.0})

    @property
    def unwrapped(self) -> AgentState:
        return self


class CatUrbanMultiEnv(ParallelEnv):
    """
    ## Description
    Several learning egos drive their own routes through one town among background
    traffic and pedestrians: the multi-agent form of ``CatUrban-Teacher-v0`` /
    ``CatUrban-Student-v0`` / ``CatUrban-Both-v0``, as a PettingZoo ``ParallelEnv``.
    Each ego is scored on its route with the CARLA leaderboard 1.0 rules, has its
    own Roach reward, GNSS goal and command, and sees the other egos as cars in
    its BEV and cameras. Background vehicles follow, and brake for, every ego;
    egos hitting each other get a ``vehicle`` infraction each.

    ## Action Space
    Per agent ``Box(-1, 1, (2,), float32)``: ``[steer, acceleration]``, as in the
    single-agent envs (steer > 0 turns right; acceleration > 0 throttle, < 0
    brake). Out-of-range values are clipped; NaN, inf or a wrong shape raise
    ``ValueError``, as does an action missing for a live agent or given for an
    agent that is not live.

    ## Observation Space
    Per agent a flat ``Dict``, the single-agent envs' spaces:

    | ``observation`` | keys |
    |---|---|
    | ``teacher`` | ``bev``, ``goal``, ``command``, ``speed`` |
    | ``student`` | ``rgb_left``, ``rgb_front``, ``rgb_right``, ``goal``, ``command``, ``speed`` |
    | ``both`` | the union |

    ## Rewards
    Roach's shaped reward of each ego (see ``CatUrbanTeacherEnv``); the other egos
    count as vehicles for its hazard speed.

    ## Starting State
    The egos stand at the starts of distinct training routes of the town, drawn
    from the seed, at least 12 m apart; no background vehicle starts within 15 m
    of an ego.

    ## Episode End
    An ego's episode ends on the single-agent rules (route completed, route
    deviation, blocked, timeout; with ``terminate_on_infraction`` also collisions
    and red lights): it is terminated, gets ``infos[agent]["score"]`` (its route
    score record) and leaves ``agents``. Its car leaves the world at the same
    moment (as CARLA removes a finished hero): from the next tick on nobody sees,
    hits or follows it. After ``max_steps`` ticks every ego still driving is
    truncated, its score record with status ``failed`` (the cap is no leaderboard
    ending). The episode is over when ``agents`` is empty.

    ## Arguments
    ``pettingzoo.make("parallel", "CatUrbanMulti-v0", **settings)`` or
    ``CatUrbanMultiEnv(**settings)``: every single-agent setting (``town``,
    ``traffic``, ``bev_channels``, ...; ``route`` is ego_0's training route) plus
    ``num_agents`` (default 2), ``observation`` (teacher, student, both) and
    ``max_steps`` (default 20,000; PettingZoo's ``max_cycles`` is accepted for it).
    Unknown keys or bad values raise ``ValueError``. ``render_mode="rgb_array"``
    gives the colour BEV of ego_0 (of the first ego still driving once ego_0 is
    done). ``reset(options={"routes": [...], "town": ..., "weather": ...})`` drives given routes
    (a ``Route`` or a training route index per agent, placed as given).

    ## Version History
    * v0: first version.
    """

    metadata = {"name": MULTI_ENV_ID, "render_modes": ["rgb_array"], "render_fps": int(round(1.0 / DT_S)), "is_parallelizable": True}

    def __init__(self, render_mode: str | None = None, max_cycles: int | None = None, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is invalid: expected None or one of {self.metadata['render_modes']}")
        if max_cycles is not None:
            if "max_steps" in kwargs:
                raise ValueError("give max_steps or max_cycles (its PettingZoo name), not both")
            kwargs["max_steps"] = max_cycles
        self.settings: MultiEnvSettings = parse_settings(kwargs, MultiEnvSettings)
        self.render_mode = render_mode
        s = self.settings
        self.possible_agents = [f"ego_{k}" for k in range(s.num_agents)]
        self.agents: list[str] = []
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.possible_agents}
        self.observation_spaces = {a: spaces.Dict(self._observation_space_items()) for a in self.possible_agents}
        self._cameras = None
        self._cameras_town: str | None = None
        self.weather: str = s.weather
        if s.observation in ("student", "both"):
            from cat_gym.sensors.camera import CameraRenderer  # the student's sensors, only where they are needed

            self._camera_class = CameraRenderer
        self.world: World | None = None
        self.np_random: np.random.Generator | None = None
        self._egos: dict[str, AgentState] = {}
        self._renderers: dict[tuple[str, str], BevRenderer] = {}
        self._steps = 0

    # -- spaces -----------------------------------------------------------------------------
    def _observation_space_items(self) -> dict[str, spaces.Space]:
        s = self.settings
        items: dict[str, spaces.Space] = {}
        if s.observation in ("teacher", "both"):
            channels = len(BEV_CHANNEL_PRESETS[s.bev_channels])
            items["bev"] = spaces.Box(0, 255, shape=(channels, s.bev_size, s.bev_size), dtype=np.uint8)
        if s.observation in ("student", "both"):
            width, height = s.camera_size
            for name in ("rgb_left", "rgb_front", "rgb_right"):
                items[name] = spaces.Box(0, 255, shape=(3, height, width), dtype=np.uint8)
        items["goal"] = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        items["command"] = spaces.Discrete(6)
        items["speed"] = spaces.Box(0.0, np.inf, shape=(1,), dtype=np.float32)
        return items

    def observation_space(self, agent: str) -> spaces.Dict:
        """The agent's observation space (the same object on every call)."""
        return self._per_agent(self.observation_spaces, agent)

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action space (the same object on every call)."""
        return self._per_agent(self.action_spaces, agent)

    def _per_agent(self, table: dict, agent: str):
        try:
            return table[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}; agents: {', '.join(self.possible_agents)}") from None

    # -- episode ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; returns ``(observations, infos)`` keyed by agent.

        ``options`` may hold ``routes`` (one ``Route`` or training route index per
        agent, used as given, starts not checked), ``town`` and ``weather`` (else the
        setting's); other keys are ignored with a warning.
        """
        if seed is not None or self.np_random is None:
            self.np_random, _ = seeding.np_random(seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            warnings.warn(f"ignoring unknown reset option(s) {unknown}; valid options: {', '.join(RESET_OPTIONS)}", stacklevel=2)
        s = self.settings
        self.set_weather(options.get("weather", s.weather))
        rng = self.np_random
        routes = options.get("routes")
        if routes is not None and len(routes) != s.num_agents:
            raise ValueError(f"reset option routes needs one route per agent ({s.num_agents}), got {len(routes)}")
        town_name = options.get("town", s.town)
        custom = [r for r in routes or () if isinstance(r, Route)]
        if custom:
            if len({r.town for r in custom}) > 1:
                raise ValueError(f"reset option routes lie in several towns: {sorted({r.town for r in custom})}")
            town_name = custom[0].town
        if town_name is None:
            town_name = TOWN_NAMES[int(rng.integers(len(TOWN_NAMES)))]
        if town_name not in TOWN_NAMES:
            raise ValueError(f"unknown town {town_name!r}; valid towns: {', '.join(TOWN_NAMES)}")
        town = load_town(town_name)
        if self.world is None or self.world.town.name != town_name:
            self.world = World(town)
        chosen = self._given_routes(town, routes) if routes is not None else self._draw_routes(town, rng)

        if s.num_vehicles is not None:
            num_vehicles = s.num_vehicles
        elif s.traffic == "dense":
            num_vehicles = None
        elif s.traffic == "regular":
            num_vehicles = int(REGULAR_VEHICLE_FRACTION * len(town.spawn_lane))
        else:
            num_vehicles = 0
        num_pedestrians = s.num_pedestrians if s.num_pedestrians is not None else PEDESTRIANS[s.traffic]
        poses = [(float(r.points[0, 0]), float(r.points[0, 1]), float(r.yaw[0])) for r, _ in chosen]
        self.world.reset(rng, poses[0], num_vehicles, num_pedestrians, extra_egos=poses[1:])
        for k, (route, _) in enumerate(chosen):
            self.world.set_ego_route(k, route.lane)
        if not s.sudden_crossings:
            self.world.pedestrians.sudden_crossing_per_s = 0.0

        self._egos = {}
        for k, (name, (route, route_name)) in enumerate(zip(self.possible_agents, chosen)):
            view = EgoView(self.world, k)
            ego = AgentState(name, k, view, route, route_name, RouteTracker(route), RouteScorer(town, route.length_m), GoalPlanner(route))
            ego.tracker.update(*view.ego[:3])
            ego.reward_fn = RoachReward(ego, s.desired_speed_mps)
            self._update_goal(ego)
            self._egos[name] = ego
        self.agents = list(self.possible_agents)
        self._steps = 0
        observations = {a: self._observation(self._egos[a]) for a in self.agents}
        infos = {a: self._info(self._egos[a]) for a in self.agents}
        return observations, infos

    def _given_routes(self, town: TownMap, routes) -> list[tuple[Route, str]]:
        s = self.settings
        out = []
        for r in routes:
            if isinstance(r, Route):
                out.append((r, f"{town.name}/custom"))
            elif isinstance(r, (int, np.integer)) and not isinstance(r, bool) and r >= 0:
                out.append((training_route(town, int(r), *s.route_length_m), f"{town.name}/{int(r)}"))
            else:
                raise ValueError(f"reset option routes: expected a Route or a training route index >= 0, got {r!r}")
        return out

    def _draw_routes(self, town: TownMap, rng: np.random.Generator) -> list[tuple[Route, str]]:
        """Distinct training routes, one per agent, starting at least ``MIN_START_SEPARATION_M`` apart."""
        s = self.settings
        candidates = rng.permutation(TRAINING_ROUTES_PER_TOWN).tolist()
        if s.route is not None:
            candidates = [s.route] + [c for c in candidates if c != s.route]
        out: list[tuple[Route, str]] = []
        for index in candidates:
            route = training_route(town, int(index), *s.route_length_m)
            start = route.points[0]
            if all(math.dist(start, other.points[0]) >= MIN_START_SEPARATION_M for other, _ in out):
                out.append((route, f"{town.name}/{int(index)}"))
                if len(out) == s.num_agents:
                    return out
        raise ValueError(f"{town.name} has no {s.num_agents} training routes starting {MIN_START_SEPARATION_M} m apart; use fewer agents")

    def _update_goal(self, ego: AgentState) -> None:
        state = ego.world.ego
        s = self.settings
        noise = self.np_random.normal(0.0, s.gnss_noise_m, size=2) if s.gnss_noise_m > 0 else np.zeros(2)
        position = state[:2] + noise
        goal, command = ego.goal_planner.step(position)
        ego.goal_ego = world_to_ego(goal, position[0], position[1], float(state[2])).astype(np.float32)
        ego.command = command

    def step(self, actions: Mapping[str, Any]):
        """Advance every live agent one tick; returns ``(observations, rewards,
        terminations, truncations, infos)`` keyed by the agents live before the step."""
        if self.world is None or not self.agents:
            raise gym.error.ResetNeeded("call reset() before step() (and after every agent is done)")
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict {{agent: [steer, acceleration]}}, got {type(actions).__name__}")
        live = list(self.agents)
        extra = sorted(set(actions) - set(live), key=str)
        if extra:
            raise ValueError(f"actions for {extra}, which are not live agents; live agents: {', '.join(live)}")
        missing = [a for a in live if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}; every live agent needs one")
        checked = {}
        for agent in live:
            try:
                checked[agent] = _check_action(actions[agent])
            except ValueError as exc:
                raise ValueError(f"{agent}: {exc}") from exc

        world = self.world
        egos = [self._egos[a] for a in live]
        before = [(e.world.ego_front(), e.world.ego[:2].copy()) for e in egos]
        controls: list[tuple[float, float] | None] = [None] * world.num_egos
        for e in egos:
            controls[e.index] = checked[e.name]
        applied = world.tick_many(controls)
        self._steps += 1
        s = self.settings
        rewards, terminations, truncations, infos = {}, {}, {}, {}
        for e, (prev_front, prev_xy) in zip(egos, before):
            view = e.world
            steer = checked[e.name][0]
            prev_steer = e.last_control["steer"]
            e.last_control = applied[e.index]
            e.tracker.update(*view.ego[:3])
            other_ids, other_boxes = view.other_egos()
            new = e.scorer.update(view, e.tracker, prev_front, prev_xy, (other_ids, other_boxes))
            self._update_goal(e)
            status = e.scorer.status
            infraction_end = None
            if s.terminate_on_infraction and any(r["kind"] in ("vehicle", "pedestrian", "layout", "red_light") for r in new):
                infraction_end = "collision" if any(r["kind"] != "red_light" for r in new) else "red_light"
            terminated = status is not None or infraction_end is not None
            truncated = not terminated and self._steps >= s.max_steps
            rewards[e.name] = float(e.reward_fn(steer, prev_steer, terminated, infraction_end, other_boxes[:, :2]))
            terminations[e.name] = bool(terminated)
            truncations[e.name] = bool(truncated)
        # observations after every ego's criteria, with the finished cars still in place this tick
        observations = {e.name: self._observation(e) for e in egos}
        for e in egos:
            info = self._info(e)
            if terminations[e.name] or truncations[e.name]:
                # an RL-style infraction ending or the step cap is no leaderboard status: recorded as failed
                info["score"] = self.score_record(e.name, e.scorer.status or "failed")
                world.remove_ego(e.index)
            infos[e.name] = info
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def agent_state(self, agent: str) -> AgentState:
        """The episode state of an agent (also after it is done, until the next reset)."""
        return self._per_agent(self._egos, agent)

    def score_record(self, agent: str, status: str | None = None, repetition: int = 0) -> dict:
        """The leaderboard score record of an agent's route so far (``status`` overrides)."""
        e = self.agent_state(agent)
        return e.scorer.record(e.route_name, self.world.town.name, self.weather, repetition, status)

    def set_weather(self, name: str) -> None:
        """Change the weather x daylight (cameras only) from the next observation on, as the
        single-agent envs' ``set_weather``; ValueError lists the valid names."""
        from cat_gym.sensors.weather_look import weather_look

        weather_look(name)  # validates
        self.weather = name
        if self._cameras is not None:
            self._cameras.set_weather(name)

    # -- observation --------------------------------------------------------------------------
    def _bev_renderer(self, channels: str | None = None) -> BevRenderer:
        channels = channels or self.settings.bev_channels
        key = (self.world.town.name, channels)
        if key not in self._renderers:
            s = self.settings
            self._renderers[key] = BevRenderer(self.world.town, size_px=s.bev_size, pixels_per_meter=s.pixels_per_meter,
                                               ego_offset_px=bev_ego_offset_px(s.bev_size), channels=channels)
        return self._renderers[key]

    def _camera_renderer(self):
        if self._cameras is None or self._cameras_town != self.world.town.name:
            s = self.settings
            self._cameras = self._camera_class(self.world.town, size=s.camera_size, weather=self.weather, rig=s.camera_rig)
            self._cameras_town = self.world.town.name
        return self._cameras

    def _route_ahead(self, ego: AgentState) -> np.ndarray:
        i = ego.tracker.index
        return ego.route.points[i : i + ROUTE_AHEAD_POINTS]

    def _observation(self, ego: AgentState) -> dict[str, Any]:
        mode = self.settings.observation
        history = list(ego.world.history)
        obs: dict[str, Any] = {}
        if mode in ("teacher", "both"):
            obs["bev"] = self._bev_renderer().render(history, self._route_ahead(ego))
        if mode in ("student", "both"):
            obs.update(self._camera_renderer().render(history))
        obs["goal"] = ego.goal_ego
        obs["command"] = int(ego.command)
        obs["speed"] = np.array([ego.world.ego[3]], dtype=np.float32)
        return obs

    def _info(self, ego: AgentState) -> dict[str, Any]:
        return {
            "route_completion": float(ego.scorer.completion.route_completion),
            "infractions": list(ego.scorer.infractions),
            "num_vehicles": self.world.traffic.count,
            "num_pedestrians": self.world.pedestrians.count,
            "control": dict(ego.last_control),
            "town": self.world.town.name,
            "route_length_m": ego.route.length_m,
            "t": self.world.t,
        }

    def render(self):
        """Colour BEV (H, W, 3) uint8 of ego_0, or of the first ego still driving once ego_0 is done."""
        if self.render_mode != "rgb_array" or self.world is None or not self._egos:
            return None
        ego = self._egos[self.agents[0] if self.agents else self.possible_agents[0]]
        bev = self._bev_renderer("full").render(list(ego.world.history), self._route_ahead(ego))
        return colorize_bev(bev)

    def close(self) -> None:
        self._renderers.clear()
        self._cameras = None


def register_multi() -> None:
    """Register ``CatUrbanMulti-v0`` in PettingZoo's parallel registry (idempotent, so that
    worker processes may import again): ``pettingzoo.make("parallel", "CatUrbanMulti-v0", **settings)``."""
    from cat_gym.registration import register_envs

    register_envs()
