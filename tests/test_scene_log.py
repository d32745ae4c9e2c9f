"""Scene logs (cat_gym.data): exact round trip to the live observations, waypoint labels,
atomic writes, size on disk, splits by route."""

from collections import deque
from dataclasses import fields
from types import SimpleNamespace

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

import cat_gym  # noqa: F401  (registers the environments)
from cat_gym.data.dataset import SceneLogDataset, split_by_route
from cat_gym.data.scene_log import SceneLog, SceneLogWriter, log_bytes_per_tick
from cat_gym.envs.urban import CatUrbanEnv
from cat_gym.world.routes import LANEFOLLOW, Route
from cat_gym.world.state import Snapshot
from policies.route_follower import RouteFollower

WEATHERS = ("ClearNoon", "HardRainNight", "WetSunset", "CloudyDawn", "SoftRainTwilight", "ClearNight", "WetCloudyMorning")
ROUND_TRIP_TICKS = 60


def _assert_same_snapshot(live: Snapshot, logged: Snapshot) -> None:
    assert logged.t == live.t
    for f in fields(Snapshot):
        a, b = np.asarray(getattr(live, f.name)), np.asarray(getattr(logged, f.name))
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), f.name


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    """Drive Town02 (regular traffic, cpu preset, the weather changed every 10 ticks) and log it;
    a paper-size teacher env replays the same actions from the same seed alongside."""
    path = tmp_path_factory.mktemp("logs") / "town02.h5"
    env = gym.make("CatUrban-Both-v0", town="Town02", traffic="regular", preset="cpu", weather=WEATHERS[0])
    teacher = gym.make("CatUrban-Teacher-v0", town="Town02", traffic="regular", preset="paper")
    driver = RouteFollower()
    obs, _ = env.reset(seed=3)
    teacher_obs, _ = teacher.reset(seed=3)
    live = env.unwrapped
    record = {"obs": [obs], "paper_bev": [teacher_obs["bev"]], "snapshots": [live.world.history[-1]], "weather": [live.weather],
              "actions": [], "controls": []}
    with SceneLogWriter(path, "Town02", live.route, meta=live.settings.as_dict()) as log:
        log.append(live)
        for t in range(1, ROUND_TRIP_TICKS + 1):
            action = driver.act(env)
            obs, _, terminated, truncated, info = env.step(action)
            teacher_obs, *_ = teacher.step(action)
            assert not (terminated or truncated)
            assert np.array_equal(teacher.unwrapped.world.ego, live.world.ego)  # the replay drives the same world
            log.append(live, action, {"target_speed": driver.target_speed_mps, "pair": [t, -t]})
            record["obs"].append(obs)
            record["paper_bev"].append(teacher_obs["bev"])
            record["snapshots"].append(live.world.history[-1])
            record["weather"].append(live.weather)
            record["actions"].append(action)
            record["controls"].append([info["control"][k] for k in ("throttle", "steer", "brake")])
            if t % 10 == 0:  # shows from the next observation on
                live.set_weather(WEATHERS[t // 10])
    env.close()
    teacher.close()
    return path, record


def test_log_holds_the_live_world_state(round_trip):
    path, rec = round_trip
    with SceneLog(path) as log:
        assert len(log) == ROUND_TRIP_TICKS + 1 and log.town == "Town02"
        assert log.meta["preset"] == "cpu"
        for t, live in enumerate(rec["snapshots"]):
            _assert_same_snapshot(live, log.snapshot(t))
            assert log.weather(t) == rec["weather"][t]
            obs = rec["obs"][t]
            assert np.array_equal(log.goal(t), obs["goal"]) and log.goal(t).dtype == np.float32
            assert log.command(t) == obs["command"]
            assert np.array_equal(log.speed(t), obs["speed"]) and log.speed(t).dtype == np.float32
        # the history matches the live deque (16 snapshots, fewer right after reset)
        for t in (0, 7, 15, 16, ROUND_TRIP_TICKS):
            history = log.history(t)
            assert [s.t for s in history] == [s.t for s in rec["snapshots"][max(0, t - 15) : t + 1]]
            _assert_same_snapshot(rec["snapshots"][max(0, t - 15)], history[0])
        # the decision of tick t is the action given to the step that followed it
        for t, action in enumerate(rec["actions"]):
            assert np.array_equal(log.action(t), np.asarray(action, np.float32))
            assert np.allclose(log.control(t), rec["controls"][t])
            assert log.labels(t)["target_speed"] == pytest.approx(6.0)
            assert np.array_equal(log.labels(t)["pair"], [t + 1, -(t + 1)])
        last = ROUND_TRIP_TICKS
        assert np.isnan(log.action(last)).all() and np.isnan(log.labels(last)["target_speed"])
        with pytest.raises(IndexError):
            log.snapshot(last + 1)


def test_dataset_renders_the_live_observations_exactly(round_trip):
    path, rec = round_trip
    ds = SceneLogDataset(path, observation="both", preset="cpu")
    assert len(ds) == ROUND_TRIP_TICKS + 1
    assert {"bev", "rgb_left", "rgb_front", "rgb_right", "goal", "command", "speed"} == set(rec["obs"][0])
    for t, obs in enumerate(rec["obs"]):
        sample = ds.sample(0, t)
        for key, value in obs.items():
            assert np.array_equal(np.asarray(sample[key]), np.asarray(value)), (t, key)
    # the weather changes show in the images: the same tick in another weather differs
    night = SceneLogDataset(path, observation="student", preset="cpu", weather_override="HardRainNight").sample(0, 5)
    assert not np.array_equal(night["rgb_front"], rec["obs"][5]["rgb_front"])
    # the same log at the paper size gives the paper-size teacher env's BEV
    paper = SceneLogDataset(path, observation="teacher", preset="paper")
    for t, bev in enumerate(rec["paper_bev"]):
        assert bev.shape == (21, 192, 192)
        assert np.array_equal(paper.sample(0, t)["bev"], bev), t


def test_dataset_items_are_tensors_with_labels(round_trip):
    path, _ = round_trip
    ds = SceneLogDataset(path, observation="both", preset="cpu", require_valid_waypoints=True)
    assert len(ds) == ROUND_TRIP_TICKS + 1 - 25
    item = ds[3]
    assert item["bev"].dtype == torch.uint8 and item["bev"].shape == (21, 96, 96)
    assert item["rgb_front"].dtype == torch.uint8 and item["rgb_front"].shape == (3, 90, 160)
    assert item["goal"].dtype == torch.float32 and item["goal"].shape == (2,)
    assert item["command"].dtype == torch.int64 and item["command"].shape == ()
    assert item["speed"].shape == (1,) and item["action"].shape == (2,) and item["control"].shape == (3,)
    assert item["waypoints"].dtype == torch.float32 and item["waypoints"].shape == (10, 2)
    assert bool(item["waypoints_valid"]) and set(ds.label_names) == {"target_speed", "pair"}
    # the route follower drives forward: waypoints ahead, increasing
    assert (item["waypoints"][1:, 0] > item["waypoints"][:-1, 0]).all()
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True, num_workers=2)))
    assert batch["rgb_left"].shape == (4, 3, 90, 160) and batch["waypoints"].shape == (4, 10, 2)
    for bad, match in (({"observation": "lidar"}, "observation"), ({"preset": "huge"}, "preset"), ({"weather_override": "Sunny"}, "weather"),
                       ({"bev_size": 4}, "bev_size"), ({"bev_channels": "all"}, "bev_channels")):
        with pytest.raises(ValueError, match=match):
            SceneLogDataset(path, **bad)


# -- logs of a hand-made world state ---------------------------------------------------------------

class _ScriptedEnv:
    """The attributes of an unwrapped CatUrban env that ``SceneLogWriter.append`` reads,
    driven along a straight line at constant speed."""

    def __init__(self, speed_mps: float = 5.0, yaw_rad: float = 0.6, start=(10.0, -20.0)):
        self.speed_mps, self.yaw_rad, self.start = speed_mps, yaw_rad, np.asarray(start, float)
        direction = np.array([np.cos(yaw_rad), np.sin(yaw_rad)])
        points = self.start + np.arange(200.0)[:, None] * direction
        self.route = Route(town="Town02", points=points, yaw=np.full(200, yaw_rad), lane=np.zeros(200, np.int32),
                           command=np.full(200, LANEFOLLOW, np.int8), goal_index=np.array([50, 100, 199]))
        self.weather = "ClearNoon"
        self.world = SimpleNamespace(town=SimpleNamespace(name="Town02"), history=deque(maxlen=16))
        self.tracker = SimpleNamespace(index=0)
        self.observed_command = LANEFOLLOW
        self.tick = -1
        self.step()

    def step(self) -> None:
        self.tick += 1
        t = round(self.tick * 0.1, 6)
        x, y = self.start + self.speed_mps * t * np.array([np.cos(self.yaw_rad), np.sin(self.yaw_rad)])
        n = self.tick % 3  # a few actors, their number changing every tick
        snap = Snapshot(t=t, ego=np.array([x, y, self.yaw_rad, self.speed_mps, 0.0, 4.6, 2.0]),
                        vehicle_id=np.arange(n, dtype=np.int32), vehicle_pose=np.full((n, 3), float(self.tick)), vehicle_speed=np.ones(n),
                        vehicle_yaw_rate=np.zeros(n), vehicle_size=np.tile([4.5, 1.9], (n, 1)), vehicle_kind=np.zeros(n, np.int8),
                        pedestrian_id=np.arange(2, dtype=np.int32) + 100_000, pedestrian_pose=np.zeros((2, 3)), pedestrian_speed=np.ones(2),
                        light_state=np.full(4, self.tick % 3, np.uint8), ego_control=np.array([0.5, 0.0, 0.0]))
        self.world.history.append(snap)
        self.world.ego = snap.ego
        self.tracker.index = int(self.speed_mps * t)
        self.observed_goal = np.array([30.0 - self.tick, 0.5], np.float32)


def _write_scripted(path, ticks: int, **kw) -> _ScriptedEnv:
    env = _ScriptedEnv(**kw)
    with SceneLogWriter(path, "Town02", env.route, meta={"driver": "scripted"}) as log:
        log.append(env)
        for _ in range(ticks - 1):
            env.step()
            log.append(env, np.array([0.0, 0.3]))
    return env


def test_waypoints_of_a_straight_constant_speed_drive(tmp_path):
    path = tmp_path / "straight.h5"
    _write_scripted(path, ticks=40, speed_mps=5.0, yaw_rad=0.6)
    with SceneLog(path) as log:
        expected = np.stack([5.0 * 0.25 * np.arange(1, 11), np.zeros(10)], axis=1)  # 1.25 m apart, straight ahead
        for t in (0, 4, 14):
            wp = log.waypoints(t)
            assert wp.dtype == np.float32 and wp.shape == (10, 2)
            np.testing.assert_allclose(wp, expected, atol=1e-4)
            assert log.valid_waypoints(t)
        # past the end the last pose is held: tick 30 sees 9 ticks = 4.5 m of future
        assert not log.valid_waypoints(15) and log.valid_waypoints(14)
        wp = log.waypoints(30)
        np.testing.assert_allclose(wp[:3, 0], [1.25, 2.5, 3.75], atol=1e-4)
        np.testing.assert_allclose(wp[4:, 0], 4.5, atol=1e-4)
        assert log.route_index(10) == 5 and np.array_equal(log.route_ahead(10), log.route.points[5:85])
        assert len(log.snapshot(4).vehicle_id) == 1 and len(log.snapshot(5).vehicle_id) == 2


def test_interrupted_write_leaves_no_file(tmp_path):
    target = tmp_path / "logs" / "route.h5"
    env = _ScriptedEnv()
    with pytest.raises(RuntimeError, match="collector crashed"), SceneLogWriter(target, "Town02", env.route) as log:
        log.append(env)
        env.step()
        log.append(env, [0.0, 0.5])
        assert log.tmp_path.exists() and not target.exists()
        raise RuntimeError("collector crashed")
    assert not target.exists() and list(target.parent.iterdir()) == []
    # an explicit discard does the same
    log = SceneLogWriter(target, "Town02", env.route)
    log.discard()
    assert list(target.parent.iterdir()) == []
    # a completed log exists under its name alone and reads back
    _write_scripted(target, ticks=12)
    assert [p.name for p in target.parent.iterdir()] == ["route.h5"]
    with SceneLog(target) as log:
        assert len(log) == 12 and log.meta == {"driver": "scripted"}
        assert np.array_equal(log.action(3), np.array([0.0, 0.3], np.float32))
        assert log.snapshot(11).t == pytest.approx(1.1)


def test_writer_rejects_missed_ticks_and_bad_calls(tmp_path):
    env = _ScriptedEnv()
    with SceneLogWriter(tmp_path / "a.h5", "Town02", env.route) as log:
        with pytest.raises(ValueError, match="no action"):
            log.append(env, [0.0, 0.0])
        log.append(env)
        env.step()
        with pytest.raises(ValueError, match="pass the action"):
            log.append(env)
        with pytest.raises(ValueError, match="steer, acceleration"):
            log.append(env, [0.0, 0.0, 1.0])
        with pytest.raises(ValueError, match="label names"):
            log.append(env, [0.0, 0.0], {"waypoints": 1.0})
        log.append(env, [0.1, 0.2], {"target_speed": 5.0})  # a rejected call wrote nothing
        env.step()
        with pytest.raises(ValueError, match="keep the names"):
            log.append(env, [0.0, 0.0])
        env.step()
        with pytest.raises(ValueError, match="expected tick 2"):
            log.append(env, [0.0, 0.0], {"target_speed": 5.0})
    with SceneLog(tmp_path / "a.h5") as log:
        assert len(log) == 2 and np.array_equal(log.action(0), np.array([0.1, 0.2], np.float32))
        assert log.labels(0) == {"target_speed": 5.0} and np.isnan(log.labels(1)["target_speed"])
        _assert_same_snapshot(env.world.history[-3], log.snapshot(1))
    with pytest.raises(ValueError, match="town"):
        SceneLogWriter(tmp_path / "b.h5", "Town05", env.route)
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]


def test_dense_town05_tick_is_small_on_disk(tmp_path):
    path = tmp_path / "town05_dense.h5"
    env = CatUrbanEnv(town="Town05", traffic="dense")
    driver = RouteFollower()
    env.reset(seed=0)
    with SceneLogWriter(path, "Town05", env.route, meta=env.settings.as_dict()) as log:
        log.append(env)
        for _ in range(50):
            action = driver.act(env)
            env.step(action)
            log.append(env, action)
    with h5py.File(path) as f:
        assert f["vehicles/pose"].shape[0] >= 51 * 200  # dense: every spawn point of Town05
    per_tick = log_bytes_per_tick(path)
    print(f"dense Town05: {per_tick:.0f} bytes per tick on disk")
    assert per_tick < 20_000


def test_split_by_route_keeps_whole_files_together(tmp_path):
    for i in range(7):
        _write_scripted(tmp_path / f"route_{i:02d}.h5", ticks=5 + i)
    train, val = split_by_route(tmp_path, val_fraction=0.3, seed=1)
    assert len(val) == 2 and len(train) == 5
    assert not set(train) & set(val) and sorted(train + val) == sorted(tmp_path.glob("*.h5"))
    assert split_by_route(tmp_path, val_fraction=0.3, seed=1) == (train, val)
    assert split_by_route(tmp_path, val_fraction=0.3, seed=2) != (train, val)
    # the datasets of the two splits hold every tick of their files and nothing of the others
    train_ds, val_ds = SceneLogDataset(train, observation="teacher", preset="cpu"), SceneLogDataset(val, observation="teacher", preset="cpu")
    ticks = {p: len(SceneLog(p)) for p in tmp_path.glob("*.h5")}
    assert len(train_ds) == sum(ticks[p] for p in train) and len(val_ds) == sum(ticks[p] for p in val)
    assert {train_ds.paths[train_ds.locate(i)[0]] for i in range(len(train_ds))} == set(train)
    with pytest.raises(ValueError, match="val_fraction"):
        split_by_route(tmp_path, val_fraction=1.0)


def test_history_in_random_order_equals_fresh_reads(tmp_path):
    """Shuffled training reads overlapping histories in any order; the snapshot cache must not evict a tick it returns."""
    path = tmp_path / "random.h5"
    _write_scripted(path, ticks=200)
    rng = np.random.default_rng(0)
    with SceneLog(path) as log, SceneLog(path) as fresh:
        for t in [int(t) for t in rng.integers(0, 200, size=300)] + [120, 100, 110, 90, 131, 99]:
            history = log.history(t)
            assert [round(s.t * 10) for s in history] == list(range(max(0, t - 15), t + 1))
            _assert_same_snapshot(fresh.snapshots(t, t + 1)[0], history[-1])
