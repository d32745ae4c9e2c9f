"""The CaT student: the alignment's geometry and sampling, the model's shapes, the loss terms and
coaching, the ablation configs, training, checkpoints and the ``cat`` agent."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import cat_gym  # noqa: F401  (registers the environments)
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.criteria.scoring import ROUTE_STATUSES
from cat_gym.presets import bev_ego_offset_px
from cat_gym.training.common import load_checkpoint
from cat_gym.training.student import ABLATIONS, StudentTask, StudentTrainConfig, train_student
from policies.losses import (above_median, bev_segmentation, chamfer_distance, coached, coaching_lambda, feature_terms, output_l1,
                             spatial_keypoints)
from policies.student.agent import StudentAgent, load_student
from policies.student.geometry import bev_cell_centres
from policies.student.model import SEG_CLASSES, AlignmentLayer, DeformableAttention, PooledProjection, Student, StudentConfig, deformable_sample
from policies.teacher import Teacher, TeacherConfig
from policies.teacher_agent import SHIPPED_CHECKPOINT as TEACHER_CHECKPOINT
from conftest import few_steps

SMALL = {"encoder_width": 8, "heads": 2, "points": 2}
"""A student quick to run in tests (the cpu preset's images and BEV maps)."""


pytestmark = pytest.mark.usefixtures("one_torch_thread")
ONE_ROUTE = {"forward_batch": 1}
"""One route is driven: forward passes of one sample rather than the lockstep batch of 16 (a 16th of the work)."""


def _cpu_config(**overrides) -> StudentConfig:
    return StudentConfig.for_teacher(TeacherConfig.from_preset("cpu", "full"), **overrides)


def _images(cfg: StudentConfig, size: int, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    width, height = cfg.camera_size
    return [torch.randint(0, 256, (size, 3, height, width), dtype=torch.uint8, generator=g) for _ in range(3)]


# --- the alignment's geometry ------------------------------------------------------------------


def test_bev_cells_are_the_ground_under_the_teachers_bev_pixels():
    centres = bev_cell_centres(12, 96, 2.5)
    offset = bev_ego_offset_px(96)
    # the cell holding the ego's pixel (row 96 - offset - 1, column 47 or 48) lies around the ego; row 0 is the farthest ahead
    row, col = (96 - offset - 1) // 8, 47 // 8
    assert abs(centres[row, col, 0]) < 3.2 and abs(centres[row, col, 1]) < 3.2
    assert centres[0, 0, 0] > 25.0 and centres[0, 0, 1] > 15.0  # ahead and left
    assert centres[-1, -1, 0] < -5.0 and centres[-1, -1, 1] < -15.0  # behind and right
    np.testing.assert_allclose(np.diff(centres[:, 0, 0]), -3.2)
    np.testing.assert_allclose(np.diff(centres[0, :, 1]), -3.2)


def test_the_module_samples_where_the_envs_cameras_see_each_cells_ground_point():
    """Ground points projected with ``env.unwrapped.cameras`` land on the image locations the alignment samples:
    with zero offsets and all the weight on one point, sampling a map that holds each pixel's own coordinates
    returns the projection; cells no camera sees are masked."""
    cfg = _cpu_config(**SMALL)
    student = Student(cfg)
    env = gym.make("CatUrban-Student-v0", preset="cpu", traffic="empty")
    try:
        env.reset(seed=0)
        cameras = env.unwrapped.cameras
        width, height = cfg.camera_size
        rows = height - cfg.crop_top
        # a value map whose two channels are each pixel's u and v (bilinear sampling of a linear ramp is exact inside)
        u, v = torch.meshgrid(torch.arange(width, dtype=torch.float32), torch.arange(rows, dtype=torch.float32) + cfg.crop_top, indexing="xy")
        for level, (_, grid, _) in zip(student.levels, cfg.feature_shapes):
            assert isinstance(level, AlignmentLayer)
            attention = level.cross_attention
            ground = bev_cell_centres(grid, cfg.bev_size, cfg.pixels_per_meter).reshape(-1, 2)
            seen_by_any = np.zeros(len(ground), bool)
            for k, camera in enumerate(cameras):
                uv = camera.project(ground)
                inside = camera.in_image(np.concatenate([ground, np.zeros((len(ground), 1))], 1)) & (uv[:, 1] >= cfg.crop_top - 0.5)
                np.testing.assert_array_equal(attention.valid[:, k].numpy(), inside)
                seen_by_any |= inside
                q = int(inside.sum())
                value = torch.stack([u, v]).view(1, 1, 1, 2, rows, width)
                locations = attention.reference[inside, k].view(1, q, 1, 1, 1, 2)
                sampled = deformable_sample(value, locations, torch.ones(1, q, 1, 1, 1))[0]
                interior = (uv[inside, 0] > 0) & (uv[inside, 0] < width - 1) & (uv[inside, 1] > cfg.crop_top) & (uv[inside, 1] < height - 1)
                np.testing.assert_allclose(sampled[interior].numpy(), uv[inside][interior], atol=1e-3)
            np.testing.assert_array_equal(attention.valid.any(1).numpy(), seen_by_any)
            # the ground behind the cameras is seen by none (the 3 x 3 grid has no cell centre there)
            behind = ground[:, 0] < -2.0
            assert behind.any() == (grid > 3) and not seen_by_any[behind].any()
    finally:
        env.close()


def _bilinear(value: np.ndarray, x: float, y: float) -> np.ndarray:
    """grid_sample's bilinear sample (align_corners=False, zeros outside) of a (C, h, w) map, written out."""
    c, h, w = value.shape
    px, py = (x + 1.0) * w / 2.0 - 0.5, (y + 1.0) * h / 2.0 - 0.5
    x0, y0 = int(np.floor(px)), int(np.floor(py))
    out = np.zeros(c)
    for xi, wx in ((x0, 1.0 - (px - x0)), (x0 + 1, px - x0)):
        for yi, wy in ((y0, 1.0 - (py - y0)), (y0 + 1, py - y0)):
            if 0 <= xi < w and 0 <= yi < h:
                out += wx * wy * value[:, yi, xi]
    return out


def test_deformable_sampling_equals_a_slow_loop_on_a_tiny_case():
    g = torch.Generator().manual_seed(3)
    b, v, heads, c, h, w, q, p = 2, 2, 2, 3, 4, 5, 3, 2
    value = torch.randn(b, v, heads, c, h, w, generator=g, dtype=torch.float64)
    locations = torch.rand(b, q, heads, v, p, 2, generator=g, dtype=torch.float64) * 2.4 - 1.2  # some points outside
    weights = torch.rand(b, q, heads, v, p, generator=g, dtype=torch.float64)
    out = deformable_sample(value, locations, weights).numpy()
    expected = np.zeros((b, q, heads * c))
    for bi in range(b):
        for qi in range(q):
            for hi in range(heads):
                for vi in range(v):
                    for pi in range(p):
                        x, y = locations[bi, qi, hi, vi, pi].tolist()
                        expected[bi, qi, hi * c:(hi + 1) * c] += float(weights[bi, qi, hi, vi, pi]) * _bilinear(value[bi, vi, hi].numpy(), x, y)
    np.testing.assert_allclose(out, expected, atol=1e-10)


def test_a_query_no_camera_sees_gets_nothing_from_the_images():
    torch.manual_seed(0)
    reference = torch.zeros(3, 2, 2)
    valid = torch.tensor([[True, False], [False, False], [True, True]])
    attention = DeformableAttention(dim=8, value_dim=4, reference=reference, valid=valid, heads=2, points=2)
    query = torch.randn(2, 3, 8)
    maps = torch.randn(2, 2, 4, 5, 6)
    out = attention(query, maps)
    np.testing.assert_allclose(out[:, 1].detach().numpy(), attention.out_proj.bias.detach().expand(2, 8).numpy(), atol=1e-6)
    # a query sees only its valid cameras: changing the masked camera's features changes nothing for query 0
    maps2 = maps.clone()
    maps2[:, 1] += 5.0
    np.testing.assert_allclose(attention(query, maps2)[:, 0].detach().numpy(), out[:, 0].detach().numpy(), atol=1e-6)


def test_sampling_only_the_views_a_query_sees_equals_the_dense_masked_sum():
    g = torch.Generator().manual_seed(1)
    reference = torch.rand(7, 3, 2, generator=g) * 2 - 1
    valid = torch.rand(7, 3, generator=g) > 0.5
    valid[0] = False
    attention = DeformableAttention(dim=8, value_dim=4, reference=reference, valid=valid, heads=2, points=3)
    with torch.no_grad():
        for param in attention.parameters():
            param.add_(0.3 * torch.randn(param.shape, generator=g))
        query, maps = torch.randn(2, 7, 8, generator=g), torch.randn(2, 3, 4, 5, 6, generator=g)
        locations, weights = attention.sampling(query, 6, 5)
        value = attention.value_proj(maps.flatten(0, 1)).reshape(2, 3, 2, 4, 5, 6)
        dense = attention.out_proj(deformable_sample(value, locations, weights))
        np.testing.assert_allclose(attention(query, maps).numpy(), dense.numpy(), atol=1e-5)


# --- the model ---------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_the_bev_maps_have_the_shapes_of_the_teachers_distilled_maps(preset):
    teacher_cfg = TeacherConfig.from_preset(preset, "full")
    cfg = StudentConfig.for_teacher(teacher_cfg)
    assert cfg.camera_size == {"cpu": (160, 90), "paper": (480, 270)}[preset]
    student = Student(cfg).eval()
    batch = 2 if preset == "cpu" else 1
    with torch.no_grad():
        out = student(*_images(cfg, batch), torch.rand(batch, 1), torch.randn(batch, 2))
    assert [tuple(f.shape[1:]) for f in out["features"]] == Teacher(teacher_cfg).feature_shapes()
    assert out["waypoints"].shape == (batch, 6, 10, 2) and out["command_logits"].shape == (batch, 6) and out["brake_logit"].shape == (batch,)
    assert [tuple(s.shape) for s in out["seg_logits"]] == [(batch, len(SEG_CLASSES), cfg.seg_grid, cfg.seg_grid)] * 3
    if preset == "paper":
        assert (cfg.heads, cfg.points, cfg.adapter_layers, cfg.encoder_depth) == (8, 8, (4, 6, 8), "resnet34")


def test_without_alignment_the_image_features_are_pooled_onto_the_same_maps():
    cfg = _cpu_config(alignment=False, **SMALL)
    student = Student(cfg).eval()
    assert all(isinstance(level, PooledProjection) for level in student.levels)
    with torch.no_grad():
        out = student(*_images(cfg, 2), torch.rand(2, 1), torch.randn(2, 2))
    assert [tuple(f.shape[1:]) for f in out["features"]] == [(32, 12, 12), (64, 6, 6), (128, 3, 3)]


def test_bad_student_settings_are_rejected_by_name():
    with pytest.raises(ValueError, match="unknown student setting"):
        _cpu_config(wings=2)
    with pytest.raises(ValueError, match="multiple of 16"):
        _cpu_config(crop_top=7)
    with pytest.raises(ValueError, match="heads"):
        _cpu_config(heads=0)
    student = Student(_cpu_config(**SMALL))
    with pytest.raises(ValueError, match="camera image"):
        student(*[torch.zeros(1, 3, 270, 480, dtype=torch.uint8)] * 3, torch.zeros(1, 1), torch.zeros(1, 2))


# --- the loss terms ----------------------------------------------------------------------------


def test_output_and_feature_terms_vanish_on_the_teachers_own_values_and_grow_with_the_gap():
    g = torch.Generator().manual_seed(0)
    teacher = {"first_pass": torch.randn(4, 6, 10, 2, generator=g), "refinements": torch.randn(2, 4, 6, 10, 2, generator=g)}
    assert torch.all(output_l1(teacher, teacher) == 0)
    shifted = {"first_pass": teacher["first_pass"] + 0.5, "refinements": teacher["refinements"] + 0.5}
    np.testing.assert_allclose(output_l1(shifted, teacher).numpy(), 1.0, atol=1e-6)  # 0.5 first pass + 0.5 refinements
    t_map = torch.rand(4, 16, 6, 6, generator=g)
    same = feature_terms(t_map, t_map, torch.nn.Identity())
    assert all(torch.allclose(v, torch.zeros(4), atol=1e-6) for v in same.values()) and set(same) == {"l2", "adapted", "chamfer"}
    far = feature_terms(t_map + 1.0, t_map, None)
    np.testing.assert_allclose(far["l2"].numpy(), 1.0, atol=1e-6)
    assert "adapted" not in far


def test_keypoints_find_the_peak_and_chamfer_measures_the_sets_distance():
    feature_map = torch.zeros(1, 10, 9, 9)
    feature_map[0, :, 2, 6] = 50.0  # every group's peak at row 2, column 6
    keypoints = spatial_keypoints(feature_map)
    np.testing.assert_allclose(keypoints[0].numpy(), np.tile([[0.5, -0.5]], (10, 1)), atol=1e-3)
    a = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    b = torch.tensor([[[0.0, 0.5]]])
    # a -> b: (0.25 + 1.25) / 2; b -> a: 0.25
    np.testing.assert_allclose(chamfer_distance(a, b).numpy(), [0.75 + 0.25], atol=1e-6)
    assert float(chamfer_distance(a, a)) == 0.0


def test_segmentation_classes_of_a_hand_made_bev():
    from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS

    bev = torch.zeros(1, 21, 96, 96, dtype=torch.uint8)
    bev[0, 0, :, 40:56] = 255  # road
    bev[0, 2, :, 47:49] = 120  # broken lane marking
    bev[0, 6, 10:12, 50:52] = 255  # a vehicle on the road
    bev[0, 10, 60, 30] = 255  # one pedestrian pixel off the road
    bev[0, 14, 20:22, 40:48] = 255  # a red stop line
    bev[0, 14, 30:32, 40:48] = 80  # a green one
    seg = bev_segmentation(bev, BEV_CHANNEL_PRESETS["full"], 24)[0]
    names = {name: k for k, name in enumerate(SEG_CLASSES)}
    assert seg[0, 10] == names["road"] and seg[0, 0] == names["none"]
    assert seg[0, 11] == names["lane_marking"]  # the marking outranks the road in its cells
    assert seg[2, 12] == names["vehicle"] and seg[15, 7] == names["pedestrian"]  # one pixel marks its whole cell
    assert seg[5, 10] == names["red_light"] and seg[7, 10] == names["green_light"]
    basic = bev[:, list(BEV_CHANNEL_PRESETS["basic"])]
    assert torch.equal(bev_segmentation(basic, BEV_CHANNEL_PRESETS["basic"], 24)[0], seg)  # no route drawn here: the same classes


def test_coaching_eases_only_the_hard_half_and_fades_out():
    assert coaching_lambda("paced", 0.5, 0.0) == 0.5
    assert coaching_lambda("paced", 0.5, 0.15) == pytest.approx(0.25)
    assert coaching_lambda("paced", 0.5, 0.3) == 0.0 and coaching_lambda("paced", 0.5, 0.9) == 0.0
    assert coaching_lambda("periodic", 0.5, 0.55) == pytest.approx(0.25) and coaching_lambda("periodic", 0.5, 0.6) == pytest.approx(0.5)
    losses = torch.tensor([0.1, 5.0, 0.2, 3.0])
    hard = above_median(losses)
    assert hard.tolist() == [False, True, False, True]
    student, teacher = torch.zeros(4, 3), torch.ones(4, 3)
    target = coached(student.requires_grad_(), teacher, hard, 0.5)
    np.testing.assert_allclose(target.detach().numpy()[:, 0], [1.0, 0.5, 1.0, 0.5])
    assert not target.requires_grad  # the student's side is detached
    refinements = coached(torch.zeros(2, 4, 3), torch.ones(2, 4, 3), hard, 0.8, batch_dim=1)
    np.testing.assert_allclose(refinements[:, :, 0].numpy(), [[1.0, 0.2, 1.0, 0.2]] * 2, atol=1e-6)


# --- configs, training, the agent --------------------------------------------------------------


def test_every_ablation_resolves_to_its_rows_settings():
    rows = {name: StudentTrainConfig(ablation=name).resolved() for name in ABLATIONS}
    cat = rows["cat"]
    assert (cat.alignment, cat.feature_loss, cat.feature_levels, cat.coaching, cat.coaching_lambda0) == (True, "full", 3, "paced", 0.5)
    assert rows["no_coaching"].coaching == "none" and rows["no_alignment_no_coaching"].alignment is False
    assert rows["no_fd"].feature_loss == "none" and rows["no_fd"].coaching == "paced" and rows["fd_one_layer"].feature_levels == 1
    assert rows["lambda08"].coaching_lambda0 == 0.8 and rows["no_aux"].seg_weight == 0.0 and rows["no_aux"].command_weight == 0.0
    assert StudentTrainConfig(ablation="no_coaching", coaching="hard_mining").resolved().coaching == "hard_mining"  # a flag overrides
    with pytest.raises(ValueError, match="ablation"):
        StudentTrainConfig(ablation="no_wheels").resolved()
    with pytest.raises(ValueError, match="history"):  # a row without safety hints refuses a teacher that has them
        StudentTask(StudentTrainConfig(ablation="no_coaching_no_sh", teacher=str(TEACHER_CHECKPOINT)))


@pytest.fixture(scope="module")
def trained(quick_logs, tmp_path_factory):
    """A two-epoch run of a small student on the quick logs (the shipped teacher)."""
    out = tmp_path_factory.mktemp("student_run")
    cfg = StudentTrainConfig(data=str(quick_logs), out=str(out), epochs=2, samples_per_epoch=64, val_samples=32, batch_size=16, workers=0,
                             model=SMALL)
    return cfg, train_student(cfg, progress=False)


def test_training_distils_the_teacher_and_writes_a_checkpoint_the_agent_loads(trained):
    cfg, summary = trained
    history = summary["history"]
    assert len(history) == 2 and {"train_out", "train_feature", "train_seg", "train_command", "train_brake"} <= set(history[0])
    assert {"val_ade_m", "val_teacher_ade_m", "val_command_accuracy", "val_brake_accuracy"} <= set(history[-1])
    ckpt = load_checkpoint(f"{cfg.out}/best.pt", kind="student")
    assert ckpt["data"]["teacher_sha256"] and ckpt["command"].startswith("cat-gym train student")
    assert ckpt["data"]["teacher"] == "policies/checkpoints/teacher_cpu_full.pt"  # the shipped teacher, no machine's folders
    model, _ = load_student(f"{cfg.out}/best.pt")
    assert model.cfg.encoder_width == SMALL["encoder_width"]


def test_a_few_steps_lower_the_students_loss(quick_logs):
    torch.manual_seed(0)
    task = StudentTask(StudentTrainConfig(data=str(quick_logs), out="unused", workers=0, model=SMALL, coaching="none"))
    batch, losses = few_steps(task)
    assert losses[-1]["total"] < 0.7 * losses[0]["total"], [x["total"] for x in losses]
    assert losses[-1]["out"] < losses[0]["out"] and losses[-1]["seg"] < losses[0]["seg"]
    task.close()


def test_paced_coaching_changes_the_targets_only_in_its_first_share_of_training(quick_logs):
    torch.manual_seed(0)
    task = StudentTask(StudentTrainConfig(data=str(quick_logs), out="unused", workers=0, model=SMALL, epochs=10))
    train_set, _, _ = task.datasets()
    batch = torch.utils.data.default_collate([train_set[(0, i)] for i in range(0, len(train_set), len(train_set) // 8)][:8])
    model = task.build_model().eval()  # eval: the same forward pass each call
    with torch.no_grad():
        coached_loss = task.loss(model, batch, 0)["out"]  # lambda 0.5
        late = task.loss(model, batch, 5)["out"]  # lambda 0: plain distillation
        plain = task.weighted(task.loss_terms(model, batch, 0, coaching=False)[0])["out"]
    assert float(late) == pytest.approx(float(plain))
    assert float(coached_loss) < float(plain)  # the hard half's targets moved halfway to the student's own outputs
    task.close()


def test_the_cat_agent_drives_a_quick_route_end_to_end(trained, tmp_path):
    cfg, _ = trained
    checkpoint = f"{cfg.out}/best.pt"
    agent = StudentAgent(checkpoint=checkpoint)
    assert agent.observation == "student" and agent.env_settings == {"camera_size": (160, 90)}
    results = evaluate(EvalConfig(agent="cat", checkpoint=checkpoint, suite="quick", routes=[0], out=str(tmp_path / "ev"),
                                  agent_kwargs=ONE_ROUTE), progress=False)
    record = results["routes"][0]
    assert record["status"] in ROUTE_STATUSES and record["status"] != "failed", record.get("error")
    assert results["provenance"]["checkpoint_sha256"]
    with pytest.raises(ValueError, match="rgb_left"):
        agent.act(None, {"bev": np.zeros((21, 96, 96), np.uint8), "goal": np.zeros(2, np.float32), "command": 3, "speed": np.zeros(1, np.float32)})


def test_the_training_bench_measures_the_student_beside_its_teacher(quick_logs, tmp_path):
    from cat_gym.training.bench import TrainBenchConfig, run_train_bench

    result = run_train_bench(TrainBenchConfig(kind="student", data=str(quick_logs), batches=2, batch_size=8, threads=1, workers=0,
                                              precision="fp32"),
                             progress=False)
    assert result["kind"] == "student" and result["samples_per_s"] > 0 and result["model_samples_per_s"] > 0
    assert result["gflop_per_sample"] > result["reference"]["gflop_per_sample"] > 0
    assert result["reference"]["bev_channels"] == "full" and result["matmul_gflop_per_s"] > 0


def test_the_shipped_teacher_is_the_default_teacher():
    task = StudentTask(StudentTrainConfig(model=SMALL))
    assert task.teacher_cfg == TeacherConfig.from_dict(load_checkpoint(TEACHER_CHECKPOINT, "teacher")["model_config"])
    assert not any(p.requires_grad for p in task.teacher.parameters()) and not task.teacher.training
    # the seg target uses the teacher's channels; a tiny check that logits and targets line up
    seg = bev_segmentation(torch.zeros(1, 21, 96, 96, dtype=torch.uint8), task.bev_indices(), 24)
    assert F.cross_entropy(torch.zeros(1, len(SEG_CLASSES), 24, 24), seg).item() == pytest.approx(np.log(len(SEG_CLASSES)))


def test_the_rows_without_safety_hints_distil_the_shipped_history_teacher_and_record_their_precision(monkeypatch):
    from cat_gym.training import config
    from cat_gym.training.student import teacher_path, train_command
    from policies.teacher_agent import SHIPPED_TEACHERS, shipped_teacher

    assert teacher_path(StudentTrainConfig(ablation="no_coaching_no_sh")) == str(SHIPPED_TEACHERS["history"])
    assert SHIPPED_TEACHERS["history"].is_file() and SHIPPED_TEACHERS["forecast"].is_file()
    with pytest.raises(ValueError, match="no shipped teacher"):
        shipped_teacher("huge")
    monkeypatch.setattr(config, "native_bf16", lambda: False)  # the preset's bf16 is taken as fp32, and said so
    assert "--precision fp32" in train_command(StudentTrainConfig(data="d", out="o"))
    monkeypatch.setattr(config, "native_bf16", lambda: True)
    assert "--precision" not in train_command(StudentTrainConfig(data="d", out="o"))


def test_the_feature_map_figure_draws_the_teacher_beside_each_student(trained, tmp_path):
    from cat_gym.benchmark.report import figure_feature_maps

    cfg, _ = trained
    caption = figure_feature_maps(tmp_path / "maps.png", {"small student": f"{cfg.out}/best.pt"})
    assert "small student" in caption and (tmp_path / "maps.png").stat().st_size > 1000
    assert figure_feature_maps(tmp_path / "none.png", {}) is None and not (tmp_path / "none.png").exists()


def test_the_shipped_cat_checkpoint_drives_a_quick_route_to_its_end(tmp_path):
    """policies/checkpoints/cat_cpu.pt (results/student/README.md) on quick route 3, repetition 0 (it scored DS 95.5,
    RC 100 there; on the four quick routes it runs red lights and hits pedestrians and cars: DS 36.6)."""
    agent = StudentAgent(forward_batch=1)
    assert agent.checkpoint.endswith("cat_cpu.pt") and load_checkpoint(agent.checkpoint, "student")["command"].startswith("cat-gym train student")
    results = evaluate(EvalConfig(agent="cat", suite="quick", routes=[3], out=str(tmp_path / "ev"), agent_kwargs=ONE_ROUTE), progress=False)
    record = results["routes"][0]
    assert record["status"] == "completed" and record["rc"] == 100.0 and record["ds"] >= 80.0, record


def test_the_shipped_dagger_student_is_the_shipped_students_model_trained_on_with_on_policy_logs():
    """policies/checkpoints/cat_cpu_dagger.pt (results/student/README.md, first section): the row ``cat_dagger``."""
    from policies.student.agent import SHIPPED_CHECKPOINT

    dagger = load_checkpoint(SHIPPED_CHECKPOINT.with_name("cat_cpu_dagger.pt"), "student")
    shipped = load_checkpoint(SHIPPED_CHECKPOINT, "student")
    assert dagger["model_config"] == shipped["model_config"]
    command = dagger["command"]
    assert command.startswith("cat-gym train student") and "--init " in command and "--dagger-repeat 4" in command
    assert "data/dagger_cat1" in dagger["data"]["data"] and "data/dagger_cat2" in dagger["data"]["data"]
    assert dagger["data"]["teacher"] == "policies/checkpoints/teacher_cpu_full.pt"
    assert dagger["data"]["teacher_sha256"] == shipped["data"]["teacher_sha256"]
    model, _ = load_student(str(SHIPPED_CHECKPOINT.with_name("cat_cpu_dagger.pt")))
    assert not any(torch.equal(a, b) for a, b in zip(model.state_dict().values(), load_student(str(SHIPPED_CHECKPOINT))[0].state_dict().values())
                   if a.is_floating_point() and a.numel() > 100)
