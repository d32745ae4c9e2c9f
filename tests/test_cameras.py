"""Cameras, CatUrban-Student-v0 / CatUrban-Both-v0, weather, vector envs."""

import math

import cv2
import gymnasium as gym
import numpy as np
import pytest

import cat_gym  # noqa: F401  (registers the environments)
from cat_gym.sensors.camera import CAMERA_NAMES, DEFAULT_RIG, CameraRenderer, check_rig, make_rig
from cat_gym.world.state import LIGHT_GREEN, LIGHT_RED, Snapshot
from cat_gym.world.towns import load_town
from cat_gym.world.weather import WEATHER_NAMES

SMALL = (160, 90)


def _snapshot(ego_xy=(0.0, 0.0), ego_yaw=0.0, vehicles=(), pedestrians=(), light_state=None, town=None, t=0.0) -> Snapshot:
    """A scene by hand: ``vehicles`` as (x, y, yaw, length, width, id) in the world frame."""
    v = np.array([list(row[:5]) for row in vehicles], np.float64).reshape(-1, 5)
    p = np.array(pedestrians, np.float64).reshape(-1, 3)
    n_lights = len(town.light_lane) if town is not None else 0
    return Snapshot(
        t=t,
        ego=np.array([ego_xy[0], ego_xy[1], ego_yaw, 0.0, 0.0, 4.9, 2.1]),
        vehicle_id=np.array([int(row[5]) if len(row) > 5 else i + 1 for i, row in enumerate(vehicles)], np.int32),
        vehicle_pose=np.ascontiguousarray(v[:, :3]),
        vehicle_speed=np.zeros(len(v)),
        vehicle_yaw_rate=np.zeros(len(v)),
        vehicle_size=np.ascontiguousarray(v[:, 3:5]),
        vehicle_kind=np.zeros(len(v), np.int8),
        pedestrian_id=np.arange(len(p), dtype=np.int32) + 100_000,
        pedestrian_pose=np.ascontiguousarray(p),
        pedestrian_speed=np.zeros(len(p)),
        light_state=np.full(n_lights, LIGHT_GREEN, np.uint8) if light_state is None else np.asarray(light_state, np.uint8),
    )


@pytest.fixture(scope="module")
def town():
    return load_town("Town02")


def _open_road_pose(town):
    """A pose at the start of a long straight road lane, looking along it."""
    lane = int(np.argmax(np.where(town.lane_junction < 0, town.lane_length_m, 0.0)))
    pts = town.lane_polyline(lane)
    yaw = float(town.lane_point_yaw[town.lane_slice(lane)][0])
    return pts[0], yaw


def _to_world(ego_xy, yaw, x, y):
    c, s = math.cos(yaw), math.sin(yaw)
    return ego_xy[0] + c * x - s * y, ego_xy[1] + s * x + c * y


# -- the rig ----------------------------------------------------------------------------


def test_default_rig_matches_the_contract():
    cams = make_rig((480, 270))
    assert [c.name for c in cams] == list(CAMERA_NAMES)
    assert [c.yaw_deg for c in cams] == [60.0, 0.0, -60.0]
    front = cams[1]
    assert front.intrinsics.shape == (3, 3) and front.extrinsics.shape == (4, 4)
    assert math.degrees(2 * math.atan(240.0 / front.intrinsics[0, 0])) == pytest.approx(64.0)
    # camera frame: x right, y down, z forward; mounted 1.5 m behind, 2 m up
    np.testing.assert_allclose(front.rotation, [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(front.position, [-1.5, 0.0, 2.0])
    np.testing.assert_allclose(front.to_camera(np.array([-1.5, 0.0, 2.0])), 0.0, atol=1e-12)
    # the left camera looks to the ego's left (+y)
    left = cams[0]
    assert left.to_camera(np.array([-1.5, 10.0, 2.0]))[2] == pytest.approx(10.0 * math.sin(math.radians(60.0)))


def test_project_agrees_with_opencv():
    rng = np.random.default_rng(0)
    for cam in make_rig((480, 270), {"pitch_deg": 5.0}):
        forward = cam.rotation[2]
        points = cam.position + 5.0 * forward + rng.uniform(-3, 3, size=(50, 3)) + 10.0 * forward * rng.uniform(0, 1, size=(50, 1))
        rvec, _ = cv2.Rodrigues(cam.rotation)
        expected, _ = cv2.projectPoints(points, rvec, cam.translation, cam.intrinsics, None)
        np.testing.assert_allclose(cam.project(points), expected.reshape(-1, 2), rtol=1e-9, atol=1e-6)
    # behind the camera: NaN
    assert np.isnan(make_rig()[1].project(np.array([[-10.0, 0.0, 1.0]]))).all()


def test_bad_rig_and_weather_settings_name_the_valid_values():
    with pytest.raises(ValueError, match="valid keys"):
        check_rig({"fov": 90})
    with pytest.raises(ValueError, match="yaws_deg"):
        check_rig({"yaws_deg": (1, 2)})
    with pytest.raises(ValueError, match="fov_deg"):
        gym.make("CatUrban-Student-v0", camera_rig={"fov_deg": 500})
    with pytest.raises(ValueError, match="ClearNoon"):
        gym.make("CatUrban-Student-v0", weather="Sunny")
    with pytest.raises(ValueError, match="camera_size"):
        gym.make("CatUrban-Student-v0", camera_size=(0, 10))
    with pytest.raises(ValueError, match="paper"):
        gym.make("CatUrban-Student-v0", preset="gpu")
    env = gym.make("CatUrban-Student-v0", town="Town02", camera_size=SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="ClearNoon"):
        env.unwrapped.set_weather("Foggy")
    assert set(DEFAULT_RIG) >= {"yaws_deg", "fov_deg"}


# -- what the images show -------------------------------------------------------------------


def _render(renderer, snap):
    return renderer.render([snap])


def test_vehicle_appears_at_its_projected_pixel_and_only_in_the_camera_that_sees_it(town):
    renderer = CameraRenderer(town, (320, 180), "ClearNoon")
    ego_xy, yaw = _open_road_pose(town)
    base = _render(renderer, _snapshot(ego_xy, yaw, town=town))
    cams = renderer.cameras
    for cam_index, (x, y) in enumerate([(6.0, 9.0), (14.0, 0.0), (6.0, -9.0)]):
        wx, wy = _to_world(ego_xy, yaw, x, y)
        with_car = _render(renderer, _snapshot(ego_xy, yaw, [(wx, wy, yaw + 0.3, 4.5, 1.9, 7)], town=town))
        centre = np.array([x, y, 0.7])
        for j, cam in enumerate(cams):
            diff = np.abs(with_car[cam.name].astype(int) - base[cam.name].astype(int)).sum(axis=0)
            if j == cam_index:
                u, v = cam.project(centre)
                assert cam.in_image(centre)
                assert diff[int(round(v)), int(round(u))] > 30, f"{cam.name}: the car is not drawn at its projected pixel"
            else:
                assert not cam.in_image(centre)
                assert diff.max() == 0, f"{cam.name} shows a car that is outside its view"


def test_a_near_car_hides_a_far_one(town):
    renderer = CameraRenderer(town, (320, 180), "ClearNoon")
    ego_xy, yaw = _open_road_pose(town)
    near = _to_world(ego_xy, yaw, 8.0, 0.0)
    far = _to_world(ego_xy, yaw, 16.0, 0.0)
    cam = renderer.cameras[1]
    pixel = cam.project(np.array([8.0, 0.0, 0.7]))
    u, v = int(round(pixel[0])), int(round(pixel[1]))
    # vehicle colours come from the id: find two ids with clearly different colours
    ids = (3, 4)
    only_near = _render(renderer, _snapshot(ego_xy, yaw, [(*near, yaw, 4.5, 1.9, ids[0])], town=town))["rgb_front"]
    only_far = _render(renderer, _snapshot(ego_xy, yaw, [(*far, yaw, 4.5, 1.9, ids[1])], town=town))["rgb_front"]
    assert np.abs(only_near[:, v, u].astype(int) - only_far[:, v, u].astype(int)).sum() > 30
    for order in ([(*far, yaw, 4.5, 1.9, ids[1]), (*near, yaw, 4.5, 1.9, ids[0])], [(*near, yaw, 4.5, 1.9, ids[0]), (*far, yaw, 4.5, 1.9, ids[1])]):
        both = _render(renderer, _snapshot(ego_xy, yaw, order, town=town))["rgb_front"]
        np.testing.assert_array_equal(both[:, v, u], only_near[:, v, u])


def test_a_car_behind_the_near_plane_is_clipped_not_smeared(town):
    renderer = CameraRenderer(town, SMALL, "ClearNoon")
    ego_xy, yaw = _open_road_pose(town)
    # a truck whose body straddles the camera plane (half in front, half behind)
    wx, wy = _to_world(ego_xy, yaw, 0.0, 3.2)
    images = _render(renderer, _snapshot(ego_xy, yaw, [(wx, wy, yaw, 12.0, 2.5, 5)], town=town))
    for image in images.values():
        assert image.shape == (3, SMALL[1], SMALL[0])


def test_traffic_light_lamp_colour_is_visible(town):
    renderer = CameraRenderer(town, (480, 270), "ClearNoon")
    s = 0
    lane = int(town.light_lane[s])
    part = town.lane_slice(lane)
    yaw = float(town.lane_point_yaw[part][-1])
    stop = 0.5 * (town.light_p0[s] + town.light_p1[s])
    ego_xy = stop - 8.0 * np.array([math.cos(yaw), math.sin(yaw)])
    images = {}
    for state in (LIGHT_RED, LIGHT_GREEN):
        light_state = np.full(len(town.light_lane), state, np.uint8)
        images[state] = _render(renderer, _snapshot(ego_xy, yaw, light_state=light_state, town=town))["rgb_front"].astype(int)
    red = images[LIGHT_RED]
    green = images[LIGHT_GREEN]

    def is_red(image):
        return (image[0] > 200) & (image[1] < 90) & (image[2] < 90)

    def is_green(image):
        return (image[1] > 200) & (image[0] < 90) & (image[2] < 140)

    # bright red lamp pixels that are not red when the light is green, and vice versa
    assert (is_red(red) & ~is_red(green)).sum() >= 4
    assert (is_green(green) & ~is_green(red)).sum() >= 4


def test_every_weather_renders_and_night_is_darker_than_noon(town):
    renderer = CameraRenderer(town, SMALL, "ClearNoon")
    ego_xy, yaw = _open_road_pose(town)
    snap = _snapshot(ego_xy, yaw, [(*_to_world(ego_xy, yaw, 12.0, 0.0), yaw, 4.5, 1.9, 9)], town=town)
    means = {}
    images = {}
    for name in WEATHER_NAMES:
        renderer.set_weather(name)
        out = _render(renderer, snap)
        assert set(out) == set(CAMERA_NAMES)
        assert all(img.shape == (3, SMALL[1], SMALL[0]) and img.dtype == np.uint8 for img in out.values())
        images[name] = out["rgb_front"]
        means[name] = float(out["rgb_front"].mean())
    assert means["ClearNight"] < 0.5 * means["ClearNoon"]
    assert means["HardRainNoon"] < means["ClearNoon"]
    assert len({img.tobytes() for img in images.values()}) == len(WEATHER_NAMES), "two weathers render the same image"


def test_renderer_is_a_pure_function_of_the_scene(town):
    ego_xy, yaw = _open_road_pose(town)
    snap = _snapshot(ego_xy, yaw, [(*_to_world(ego_xy, yaw, 10.0, 1.0), yaw, 4.5, 1.9, 2)], [(*_to_world(ego_xy, yaw, 9.0, -5.0), 0.0)], town=town, t=3.0)
    a = CameraRenderer(town, SMALL, "SoftRainDawn").render([snap])
    b_renderer = CameraRenderer(town, SMALL, "ClearNoon")
    b_renderer.render([_snapshot(town=town)])
    b_renderer.set_weather("SoftRainDawn")
    b = b_renderer.render([snap])
    b_renderer.close()
    for name in CAMERA_NAMES:
        np.testing.assert_array_equal(a[name], b[name])


# -- environments -----------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ["CatUrban-Student-v0", "CatUrban-Both-v0"])
def test_student_and_both_envs_pass_the_checkers(env_id):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(env_id, town="Town02", preset="cpu")
    gym_check(env.unwrapped, skip_render_check=True)
    sb3_check(gym.make(env_id, town="Town02", preset="cpu"), warn=False)
    obs, _ = env.reset(seed=0)
    for name in CAMERA_NAMES:
        assert obs[name].shape == (3, 90, 160) and obs[name].dtype == np.uint8
    assert ("bev" in obs) == (env_id == "CatUrban-Both-v0")
    if "bev" in obs:
        assert obs["bev"].shape == (21, 96, 96)


def test_paper_size_and_rig_through_gym_make():
    env = gym.make("CatUrban-Student-v0", weather="HardRainSunset", town="Town02")
    cams = env.unwrapped.cameras
    assert [c.name for c in cams] == list(CAMERA_NAMES)
    obs, info = env.reset(seed=0)
    for name in CAMERA_NAMES:
        assert obs[name].shape == (3, 270, 480)
    assert env.observation_space.contains(obs)
    assert callable(cams[1].project)


def test_student_render_shows_cameras_above_the_bev():
    env = gym.make("CatUrban-Student-v0", town="Town02", preset="cpu", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    strip = np.concatenate([obs[name].transpose(1, 2, 0) for name in CAMERA_NAMES], axis=1)
    assert frame.shape[1] == strip.shape[1] and frame.shape[0] > strip.shape[0]
    np.testing.assert_array_equal(frame[: strip.shape[0]], strip)
    assert frame[strip.shape[0]:].max() > 0  # the colour BEV below


def test_student_determinism_same_seed_same_images():
    def run(seed):
        env = gym.make("CatUrban-Student-v0", town="Town02", preset="cpu", weather="WetCloudyTwilight")
        obs, _ = env.reset(seed=seed)
        frames = [obs["rgb_front"].copy()]
        for _ in range(15):
            obs, *_ = env.step(np.array([0.05, 0.5], np.float32))
            frames.append(obs["rgb_left"].copy())
        return np.stack(frames)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_async_vector_env_of_two_workers_steps():
    envs = gym.make_vec("CatUrban-Student-v0", num_envs=2, vectorization_mode="async", town="Town02", preset="cpu")
    try:
        obs, _ = envs.reset(seed=0)
        assert obs["rgb_front"].shape == (2, 3, 90, 160)
        obs, reward, terminated, truncated, info = envs.step(np.zeros((2, 2), np.float32))
        assert reward.shape == (2,) and obs["rgb_left"].shape == (2, 3, 90, 160)
    finally:
        envs.close()


def test_sb3_subproc_vec_env_with_a_plain_id():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env("CatUrban-Both-v0", n_envs=2, vec_env_cls=SubprocVecEnv, env_kwargs={"town": "Town02", "preset": "cpu"})
    try:
        obs = venv.reset()
        assert obs["rgb_front"].shape == (2, 3, 90, 160) and obs["bev"].shape == (2, 21, 96, 96)
        venv.step(np.zeros((2, 2), np.float32))
    finally:
        venv.close()
