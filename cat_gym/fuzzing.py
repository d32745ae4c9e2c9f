"""Fuzzing of the environments' settings and actions with Hypothesis (the ``dev`` extra).

Strategies:

* ``valid_settings(env_id)``: every setting of an env id drawn over its valid range,
  boundaries included (sizes kept small enough to step fast);
* ``invalid_setting(env_id)``: a valid setting with one key replaced by a wrong type,
  an out-of-range or non-finite value, or an unknown key;
* ``action_runs()``: action sequences as runs of one action repeated (long runs of
  full lock and full braking among them), valid ones (inside the box, on its edges,
  huge and clipped, as lists, tuples and other float or int dtypes) mixed with bad ones
  (NaN, inf, wrong shapes, strings, booleans, complex numbers, objects).

``check_episode(env_id, settings, seed, runs)`` builds the env, resets it and plays the
runs. The contract it checks: a valid action steps and returns an observation inside
the observation space with a finite reward; a bad action raises ``ValueError`` and
leaves the state untouched (ego, clock, route progress); an ended episode is reset.
``check_invalid_setting`` checks that a bad setting raises ``ValueError`` naming it.
``check_episode`` returns the env steps taken and the episodes begun. ``tests/test_fuzz.py`` runs a quick profile;
``scripts/fuzz.py`` the long one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from hypothesis import strategies as st

from cat_gym.envs.settings import TRAFFIC_LEVELS
from cat_gym.envs.multi import MULTI_ENV_ID
from cat_gym.registration import ENVIRONMENTS, make_env
from cat_gym.presets import PRESETS
from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS
from cat_gym.world.towns import TOWN_NAMES
from cat_gym.world.weather import WEATHER_NAMES

SINGLE_ENV_IDS = tuple(ENVIRONMENTS)
ENV_IDS = SINGLE_ENV_IDS + (MULTI_ENV_ID,)

_RIG_LIMITS = {"fov_deg": (10.0, 150.0), "x_m": (-10.0, 10.0), "y_m": (-5.0, 5.0), "z_m": (0.3, 10.0), "pitch_deg": (-45.0, 45.0)}


def _bounded(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Finite floats in [lo, hi], the two boundaries drawn often."""
    return st.one_of(st.sampled_from((lo, hi)), st.floats(lo, hi, allow_nan=False, allow_infinity=False))


def _camera_rig() -> st.SearchStrategy[dict]:
    fields = {key: _bounded(*limits) for key, limits in _RIG_LIMITS.items()}
    fields["yaws_deg"] = st.tuples(*[_bounded(-180.0, 180.0)] * 3)
    return st.fixed_dictionaries({}, optional=fields)


def _route_length() -> st.SearchStrategy[tuple[float, float]]:
    return st.tuples(_bounded(20.0, 300.0), _bounded(0.0, 300.0)).map(lambda ab: (ab[0], ab[0] + ab[1]))


def _base_fields(env_id: str) -> dict[str, st.SearchStrategy]:
    cameras = env_id != "CatUrban-Teacher-v0"
    fields: dict[str, st.SearchStrategy] = {
        "town": st.sampled_from((None,) + tuple(TOWN_NAMES)),
        "route": st.one_of(st.none(), st.integers(0, 399), st.sampled_from((0, 10_000))),
        "traffic": st.sampled_from(TRAFFIC_LEVELS),
        "weather": st.sampled_from(WEATHER_NAMES),
        "bev_channels": st.sampled_from(tuple(BEV_CHANNEL_PRESETS)),
        "bev_size": st.one_of(st.sampled_from((32, 33, 96)), st.integers(32, 160)),
        "pixels_per_meter": _bounded(1.0, 20.0),
        "num_vehicles": st.one_of(st.none(), st.integers(0, 120), st.just(0)),
        "num_pedestrians": st.one_of(st.none(), st.integers(0, 80), st.just(0)),
        "route_length_m": _route_length(),
        "terminate_on_infraction": st.booleans(),
        "desired_speed_mps": _bounded(0.5, 25.0),
        "gnss_noise_m": _bounded(0.0, 10.0),
        "sudden_crossings": st.booleans(),
        "preset": st.sampled_from((None, "cpu")) if cameras else st.sampled_from((None,) + tuple(PRESETS)),
    }
    if cameras:  # cheap images: the paper's 480x270 is stepped by the benchmarks
        fields["camera_size"] = st.tuples(st.integers(16, 96), st.integers(16, 64))
        fields["camera_rig"] = _camera_rig()
    return fields


def valid_settings(env_id: str) -> st.SearchStrategy[dict]:
    """Keyword settings that ``env_id`` must accept, build and run with."""
    fields = _base_fields(env_id)
    if env_id == MULTI_ENV_ID:
        fields.update(num_agents=st.integers(1, 3), observation=st.sampled_from(("teacher", "student", "both")),
                      max_steps=st.one_of(st.just(1), st.integers(1, 400)),
                      camera_size=st.tuples(st.integers(16, 96), st.integers(16, 64)))
    return st.fixed_dictionaries({}, optional=fields)


_NOT_A_NUMBER = st.sampled_from(("5", "abc", None, [1], {"a": 1}, b"7", object))
_NON_FINITE = st.sampled_from((math.nan, math.inf, -math.inf))


def _invalid_values(env_id: str) -> dict[str, st.SearchStrategy]:
    """Per setting, values it must refuse."""
    bad = {
        "town": st.one_of(st.sampled_from(("Town00", "Town09", "town01", "", 1, True)), st.text(max_size=8).filter(lambda s: s not in TOWN_NAMES)),
        "route": st.one_of(st.integers(max_value=-1), st.sampled_from((True, 1.5, "3", math.nan))),
        "traffic": st.one_of(st.sampled_from(("heavy", "", None, 1)), st.text(max_size=6).filter(lambda s: s not in TRAFFIC_LEVELS)),
        "weather": st.one_of(st.sampled_from(("Sunny", "", None, 3)), st.text(max_size=10).filter(lambda s: s not in WEATHER_NAMES)),
        "bev_channels": st.sampled_from(("everything", "", None, 4, ("basic",))),
        "bev_size": st.one_of(st.sampled_from((31, 513, 0, -1, 96.0, True, "96", None)), st.integers(max_value=31), st.integers(min_value=513)),
        "pixels_per_meter": st.one_of(_NON_FINITE, _NOT_A_NUMBER, st.sampled_from((0.999, 20.001, 0, -5, True))),
        "num_vehicles": st.one_of(st.integers(max_value=-1), st.integers(min_value=2001), st.sampled_from((1.5, True, "3"))),
        "num_pedestrians": st.one_of(st.integers(max_value=-1), st.integers(min_value=2001), st.sampled_from((1.5, False, "3"))),
        "route_length_m": st.one_of(st.sampled_from(((19.9, 100.0), (100.0, 50.0), (math.nan, 100.0), (50.0, math.nan), (50.0, math.inf),
                                                     (50.0,), (50.0, 60.0, 70.0), 100.0, "long", None, (True, 100.0)))),
        "terminate_on_infraction": st.sampled_from((1, 0, "yes", None, 1.0)),
        "sudden_crossings": st.sampled_from((1, 0, "no", None)),
        "desired_speed_mps": st.one_of(_NON_FINITE, _NOT_A_NUMBER, st.sampled_from((0.49, 25.01, 0, -1, True))),
        "gnss_noise_m": st.one_of(_NON_FINITE, _NOT_A_NUMBER, st.sampled_from((-0.01, 10.01, True))),
        "preset": st.sampled_from(("large", "", 0, "CPU")),
        "camera_size": st.sampled_from(((15, 64), (64, 15), (2049, 64), (64.0, 32), (64,), (64, 32, 3), "64x32", None, (True, 32), 64)),
        "camera_rig": st.one_of(st.sampled_from(("wide", 1, [1, 2])),
                                st.sampled_from(tuple({key: value} for key, (lo, hi) in _RIG_LIMITS.items()
                                                      for value in (lo - 0.01, hi + 0.01, math.nan, math.inf, "1", None, True))),
                                st.sampled_from(({"yaws_deg": (0, 0)}, {"yaws_deg": (0, 0, 181)}, {"yaws_deg": (0, math.nan, 0)},
                                                 {"yaws_deg": "front"}, {"height": 1.0}))),
    }
    if env_id == MULTI_ENV_ID:
        bad.update(num_agents=st.sampled_from((0, 17, -1, 2.0, True, "2", None)),
                   observation=st.sampled_from(("privileged", "", None, 1)),
                   max_steps=st.sampled_from((0, -5, 1.5, True, "10", None)))
    return bad


def invalid_setting(env_id: str) -> st.SearchStrategy[tuple[dict, str]]:
    """(settings, name): valid settings with ``name`` set to a value it must refuse, or an unknown key ``name``."""

    def with_bad(base: dict, choice: tuple[str, Any]) -> tuple[dict, str]:
        name, value = choice
        return {**base, name: value}, name

    bad = _invalid_values(env_id)
    pairs = st.one_of(*[st.tuples(st.just(name), values) for name, values in bad.items()])
    unknown = st.tuples(st.sampled_from(("twon", "speed", "Town", "bev", "seed", "render", "num_agent", "")), st.integers(0, 3))
    return st.tuples(valid_settings(env_id), st.one_of(pairs, unknown)).map(lambda pair: with_bad(*pair))


# -- actions -----------------------------------------------------------------------------------
_EDGE = st.sampled_from((-1.0, 0.0, 1.0))
_IN_BOX = st.floats(-1.0, 1.0, allow_nan=False)
_HUGE = st.sampled_from((1.0, 2.0, 1e3, 1e30, 1e300, math.inf)).flatmap(lambda v: st.sampled_from((v, -v)))


def _as(dtype) -> Any:
    """A pair as an array of ``dtype``, huge values brought to the largest finite ones of the dtype (out of the box: clipped)."""
    top = float(np.finfo(dtype).max)
    return lambda p: np.array([min(max(v, -top), top) for v in p], dtype)


def _valid_action() -> st.SearchStrategy[Any]:
    pair = st.tuples(st.one_of(_EDGE, _IN_BOX, _HUGE), st.one_of(_EDGE, _IN_BOX, _HUGE))
    python = _as(np.float64)
    return st.one_of(
        pair.map(_as(np.float32)),
        pair.map(python),
        pair.map(lambda p: list(python(p))),
        pair.map(lambda p: tuple(float(v) for v in python(p))),
        st.tuples(st.integers(-3, 3), st.integers(-3, 3)).map(lambda p: np.array(p, np.int64)),
        st.tuples(st.integers(-3, 3), st.integers(-3, 3)).map(list),
        pair.map(_as(np.float16)),
    )


def _bad_action() -> st.SearchStrategy[Any]:
    finite = st.one_of(_EDGE, _IN_BOX)
    non_finite = st.tuples(st.one_of(finite, _NON_FINITE), _NON_FINITE).flatmap(lambda p: st.permutations(p))
    return st.one_of(
        non_finite.map(lambda p: np.array(p, np.float32)),
        non_finite.map(list),
        st.sampled_from((np.zeros(3), np.zeros(1), np.zeros((2, 1)), np.zeros((1, 2)), np.zeros(0), np.float32(0.5), 0.5, [], [0.1],
                         [0.1, 0.2, 0.3], [[0.1, 0.2]], "go", "0.1,0.2", ["0.1", "0.2"], None, {"steer": 0.0}, [None, 0.1],
                         [True, False], np.array([True, False]), [1j, 0.0], np.array([0.5 + 1j, 0.0]),
                         np.array([0.1, 0.2], dtype=object), np.array(["0.1", "0.2"]), [np.nan, np.nan], (0.0, math.inf))),
    )


def action_runs(max_runs: int = 12, max_length: int = 120) -> st.SearchStrategy[list[tuple[bool, Any, int]]]:
    """Lists of ``(valid, action, repeat)``: a valid action held ``repeat`` ticks (full lock
    and full braking among the long runs), or a bad action tried once."""
    extreme = st.tuples(st.sampled_from((-1.0, 1.0, 0.0)), st.sampled_from((-1.0, 1.0))).map(lambda p: np.array(p, np.float32))
    valid = st.tuples(st.just(True), st.one_of(_valid_action(), extreme), st.integers(1, max_length))
    long_extreme = st.tuples(st.just(True), extreme, st.integers(max_length, 4 * max_length))
    bad = st.tuples(st.just(False), _bad_action(), st.just(1))
    return st.lists(st.one_of(valid, valid, long_extreme, bad), min_size=1, max_size=max_runs)


# -- the checks --------------------------------------------------------------------------------
class ContractError(AssertionError):
    """The env broke the contract of ``check_episode`` (not an expected ``ValueError``)."""


def check_invalid_setting(env_id: str, settings: dict, name: str) -> int:
    """Building ``env_id`` with ``settings`` must raise ValueError naming ``name`` (returns 0: no step taken)."""
    try:
        env = make_env(env_id, **settings)
    except ValueError as exc:
        if name and name not in str(exc):
            raise ContractError(f"{env_id}: the error for bad setting {name}={settings[name]!r} does not name it: {exc}") from exc
        return 0
    env.close()
    raise ContractError(f"{env_id} accepted the bad setting {name}={settings[name]!r}")


def _state(env, multi: bool) -> tuple:
    u = env if multi else env.unwrapped
    world = u.world
    progress = tuple(u.agent_state(a).tracker.index for a in u.agents) if multi else (u.tracker.index,)
    return world.ego.copy(), float(world.t), progress


def _check_obs(space, obs, where: str) -> None:
    if not space.contains(obs):
        bad = [k for k in space.spaces if k not in obs or not space[k].contains(obs[k])]
        raise ContractError(f"{where}: observation outside its space (keys {bad})")


def check_episode(env_id: str, settings: dict, seed: int, runs: Sequence[tuple[bool, Any, int]], max_steps: int = 2000) -> tuple[int, int]:
    """Build, reset (seed) and play ``runs`` (``action_runs``) for at most ``max_steps``
    env steps, checking the contract (module docstring); returns (steps taken, episodes begun)."""
    multi = env_id == MULTI_ENV_ID
    env = make_env(env_id, **settings)
    steps, episodes = 0, 1
    try:
        obs, _ = env.reset(seed=seed)
        for valid, action, repeat in runs:
            for _ in range(repeat):
                if steps >= max_steps:
                    return steps, episodes
                if multi:
                    agent_actions = {a: action for a in env.agents}
                if not valid:
                    before = _state(env, multi)
                    try:
                        env.step(agent_actions if multi else action)
                    except ValueError:
                        after = _state(env, multi)
                        if not (np.array_equal(before[0], after[0]) and before[1:] == after[1:]):
                            raise ContractError(f"{env_id}: the bad action {action!r} changed the state") from None
                        break
                    raise ContractError(f"{env_id}: the bad action {action!r} was accepted")
                out = env.step(agent_actions if multi else action)
                steps += 1
                if multi:
                    observations, rewards, terminations, truncations, _ = out
                    for agent, agent_obs in observations.items():
                        _check_obs(env.observation_space(agent), agent_obs, f"{env_id} {agent} step {steps}")
                        if not math.isfinite(rewards[agent]):
                            raise ContractError(f"{env_id}: reward {rewards[agent]} of {agent} at step {steps}")
                    if not env.agents:
                        env.reset(seed=seed + steps)
                        episodes += 1
                else:
                    obs, reward, terminated, truncated, _ = out
                    _check_obs(env.observation_space, obs, f"{env_id} step {steps}")
                    if not math.isfinite(reward):
                        raise ContractError(f"{env_id}: reward {reward} at step {steps}")
                    if terminated or truncated:
                        env.reset(seed=seed + steps)
                        episodes += 1
        return steps, episodes
    finally:
        env.close()
