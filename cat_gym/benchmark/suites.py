"""Route suites of DESIGN section 7, fixed by code and seed.

* ``train``: 3,200 short routes, training routes 0..399 of each of the eight towns
  (the same routes an env draws when no route is set), regular traffic, a weather
  per route drawn from a fixed seed.
* ``longest6``: the six longest of 30 candidate long routes (chains of three legs
  between spawn points, at most 2 km) of each of Town01-Town06, dense traffic, each of the 36
  routes with its own weather x daylight name, and scenarios along each route:
  sudden pedestrian crossings every 120-200 m, half of them stepping out from
  behind a parked car where the route passes one.
* ``town0205``: 20 routes of Town02 and Town05 each (200-600 m, dense traffic), for
  agents trained without those towns.
* ``quick``: four short routes (Town02 and Town05, regular traffic) for demos and tests.

A ``RouteSpec`` says everything a route needs; ``build_route`` rebuilds the same
``Route`` in any process.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from cat_gym.world.routes import Route, RouteNotFound, plan_route, training_route
from cat_gym.world.state import STATIC_PARKED_CAR
from cat_gym.world.towns import TOWN_NAMES, load_town
from cat_gym.world.weather import WEATHER_NAMES

SUITE_NAMES = ("train", "longest6", "town0205", "quick")
LONGEST6_MAX_M = 2000.0
"""Longest6 candidates are at most this long (CARLA's Longest6 routes are about 1-2 km)."""
LEAD_BRAKE_ROOM_M = 50.0
"""A lead-vehicle scenario needs the route to stay on its road lane this far."""
TRAINING_ROUTES_PER_TOWN = 400


@dataclass(frozen=True)
class Scenario:
    """A scripted event along a route, triggered when the ego is ``trigger_m`` before it."""

    kind: str
    """``pedestrian_crossing`` (a pedestrian steps onto the road across the route) or
    ``lead_vehicle_brake`` (a vehicle ahead in the ego's lane stops hard); see
    ``cat_gym.envs.scenarios``."""
    route_s_m: float
    """Where along the route (metres from its start)."""
    side: int = 1
    """+1 from the right of the route, -1 from the left."""
    behind_parked_car: bool = False
    trigger_m: float = 22.0


@dataclass(frozen=True)
class RouteSpec:
    suite: str
    index: int
    """Position in the suite."""
    town: str
    weather: str
    traffic: str
    training_index: int | None = None
    """A training route of the town, or None for a chained route (``legs``)."""
    legs: tuple = ()
    """Chained routes: the ((lane, s), ...) stops the route passes, in order."""
    scenarios: tuple = field(default_factory=tuple)

    @property
    def name(self) -> str:
        return f"{self.suite}/{self.index:04d}_{self.town}"

    def build_route(self) -> Route:
        town = load_town(self.town)
        if self.training_index is not None:
            return training_route(town, self.training_index)
        return _chain(town, self.legs)


def _chain(town, stops) -> Route:
    parts = [plan_route(town, stops[k], stops[k + 1]) for k in range(len(stops) - 1)]
    points = np.concatenate([parts[0].points] + [p.points[1:] for p in parts[1:]])
    yaw = np.concatenate([parts[0].yaw] + [p.yaw[1:] for p in parts[1:]])
    lane = np.concatenate([parts[0].lane] + [p.lane[1:] for p in parts[1:]])
    command = np.concatenate([parts[0].command] + [p.command[1:] for p in parts[1:]])
    from cat_gym.world.routes import _goal_indices

    return Route(town.name, points, yaw, lane, command, _goal_indices(command))


def _town_number(name: str) -> int:
    return int(name[-2:])


def _train() -> list[RouteSpec]:
    specs = []
    for town in TOWN_NAMES:
        rng = np.random.default_rng([7, _town_number(town)])
        weathers = rng.integers(0, len(WEATHER_NAMES), size=TRAINING_ROUTES_PER_TOWN)
        for i in range(TRAINING_ROUTES_PER_TOWN):
            specs.append(RouteSpec("train", len(specs), town, WEATHER_NAMES[int(weathers[i])], "regular", training_index=i))
    return specs


def _long_route_stops(town, rng: np.random.Generator, legs: int) -> tuple | None:
    """Stops (lane, s) of a chain of ``legs`` routes between random spawn points."""
    n = len(town.spawn_lane)
    picks = rng.integers(0, n, size=legs + 1)
    stops = tuple((int(town.spawn_lane[i]), float(town.spawn_s[i])) for i in picks)
    try:
        for k in range(legs):
            plan_route(town, stops[k], stops[k + 1])
    except RouteNotFound:
        return None
    return stops


def _scenarios_along(town, route: Route, rng: np.random.Generator) -> tuple:
    """Sudden crossings every 120-200 m, from behind a parked car where one is near."""
    parked = town.static_boxes[town.static_kind == STATIC_PARKED_CAR][:, :2]
    out = []
    s = float(rng.uniform(80.0, 140.0))
    while s < route.length_m - 40.0:
        i = int(s)
        p, yaw = route.points[i], float(route.yaw[i])
        right = np.array([np.sin(yaw), -np.cos(yaw)])
        behind, side = False, 1 if rng.random() < 0.7 else -1
        if len(parked):
            d = parked - p
            close = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) < 8.0)
            if len(close) and rng.random() < 0.5:
                behind = True
                side = 1 if float(d[close[0]] @ right) > 0 else -1
        out.append(Scenario("pedestrian_crossing", s, side, behind))
        s += float(rng.uniform(120.0, 200.0))
    return tuple(out)


def _lead_brakes_along(town, route: Route, rng: np.random.Generator) -> tuple:
    """A lead vehicle braking hard every 300-500 m, where the route keeps to one road lane
    for the next ``LEAD_BRAKE_ROOM_M``."""
    out = []
    s = float(rng.uniform(150.0, 300.0))
    while s < route.length_m - LEAD_BRAKE_ROOM_M - 10.0:
        i = int(s)
        lane = int(route.lane[i])
        ahead = route.lane[i : i + int(LEAD_BRAKE_ROOM_M)]
        if town.lane_junction[lane] < 0 and np.all(ahead == lane):
            out.append(Scenario("lead_vehicle_brake", s, trigger_m=0.0))
            s += float(rng.uniform(300.0, 500.0))
        else:
            s += 10.0
    return tuple(out)


def _longest6() -> list[RouteSpec]:
    specs = []
    weathers = np.random.default_rng(66).permutation(len(WEATHER_NAMES))
    for t, town_name in enumerate(TOWN_NAMES[:6]):
        town = load_town(town_name)
        rng = np.random.default_rng([6, _town_number(town_name)])
        candidates = []
        while len(candidates) < 30:
            stops = _long_route_stops(town, rng, legs=3)
            if stops is not None:
                length = _chain(town, stops).length_m
                if length <= LONGEST6_MAX_M:
                    candidates.append((length, stops))
        candidates.sort(key=lambda c: -c[0])
        for k, (_, stops) in enumerate(candidates[:6]):
            route = _chain(town, stops)
            srng = np.random.default_rng([61, _town_number(town_name), k])
            weather = WEATHER_NAMES[int(weathers[6 * t + k])]
            lead_rng = np.random.default_rng([62, _town_number(town_name), k])
            scenarios = tuple(sorted(_scenarios_along(town, route, srng) + _lead_brakes_along(town, route, lead_rng),
                                     key=lambda sc: sc.route_s_m))
            specs.append(RouteSpec("longest6", len(specs), town_name, weather, "dense", legs=stops, scenarios=scenarios))
    return specs


def _town0205() -> list[RouteSpec]:
    specs = []
    for town_name in ("Town02", "Town05"):
        town = load_town(town_name)
        rng = np.random.default_rng([205, _town_number(town_name)])
        while sum(s.town == town_name for s in specs) < 20:
            stops = _long_route_stops(town, rng, legs=2)
            if stops is None:
                continue
            length = _chain(town, stops).length_m
            if 200.0 <= length <= 600.0:
                weather = WEATHER_NAMES[int(rng.integers(len(WEATHER_NAMES)))]
                specs.append(RouteSpec("town0205", len(specs), town_name, weather, "dense", legs=stops))
    return specs


def _quick() -> list[RouteSpec]:
    picks = [("Town02", 0, "ClearNoon"), ("Town02", 3, "WetSunset"), ("Town05", 1, "CloudyMorning"), ("Town05", 4, "SoftRainNight")]
    return [RouteSpec("quick", i, town, weather, "regular", training_index=idx) for i, (town, idx, weather) in enumerate(picks)]


@lru_cache(maxsize=None)
def _suite(name: str) -> tuple[RouteSpec, ...]:
    builders = {"train": _train, "longest6": _longest6, "town0205": _town0205, "quick": _quick}
    return tuple(builders[name]())


def get_suite(name: str, routes: list[int] | None = None) -> tuple[RouteSpec, ...]:
    """The routes of a suite, or only those at the positions ``routes`` (in that order); ValueError lists the suites,
    or names the positions outside the suite."""
    if name not in SUITE_NAMES:
        raise ValueError(f"unknown suite {name!r}; valid suites: {', '.join(SUITE_NAMES)}")
    specs = _suite(name)
    if routes is None:
        return specs
    bad = [i for i in routes if not 0 <= i < len(specs)]
    if bad:
        raise ValueError(f"route positions {bad} are outside suite {name!r} (0..{len(specs) - 1})")
    return tuple(specs[i] for i in routes)


def parse_routes(text: str | None) -> list[int] | None:
    """Suite positions from ``--routes`` text (``0,3,5:9``; ``a:b`` is a to b-1), in the order given; None for none given."""
    if not text:
        return None
    routes: list[int] = []
    for part in text.split(","):
        try:
            if ":" in part:
                a, b = part.split(":")
                routes.extend(range(int(a), int(b)))
            else:
                routes.append(int(part))
        except ValueError:
            raise ValueError(f"--routes must be comma-separated suite positions or a:b ranges (0,3,5:9), got {text!r}") from None
    return routes


def routes_text(routes: list[int]) -> str:
    """The ``--routes`` text of suite positions, in their order, each run of consecutive ascending ones as ``a:b``
    (``[0, 3, 5, 6, 7, 8]``: ``0,3,5:9``); ``parse_routes`` reads it back to the same list."""
    parts, k = [], 0
    while k < len(routes):
        j = k
        while j + 1 < len(routes) and routes[j + 1] == routes[j] + 1:
            j += 1
        parts.append(str(routes[k]) if j == k else f"{routes[k]}:{routes[j] + 1}")
        k = j + 1
    return ",".join(parts)
