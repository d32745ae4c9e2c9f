"""The LBC-like baseline: the student's task with the ``lbc`` row (output-only distillation of the
basic teacher), its ``cat-gym train lbc`` flags, a training run and the ``lbc`` agent."""

from __future__ import annotations

import pytest
import torch

from baselines.lbc.agent import LbcAgent, load_lbc
from baselines.lbc.train import LbcTrainConfig, train_lbc
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.cli import build_parser
from cat_gym.criteria.scoring import ROUTE_STATUSES
from cat_gym.training.common import load_checkpoint
from cat_gym.training.student import StudentTask
from policies.losses import soft_bce
from policies.teacher_agent import SHIPPED_TEACHERS
from conftest import few_steps

SMALL = {"encoder_width": 8, "heads": 2, "points": 2}

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ONE_ROUTE = {"forward_batch": 1}
"""One route is driven: forward passes of one sample rather than the lockstep batch of 16 (a 16th of the work)."""


def test_the_lbc_row_distils_only_the_basic_teachers_outputs():
    cfg = LbcTrainConfig(model=SMALL).resolved()
    assert (cfg.feature_loss, cfg.coaching, cfg.seg_weight, cfg.command_weight) == ("none", "none", 0.0, 0.0)
    task = StudentTask(cfg)
    assert task.kind == "lbc" and task.teacher_cfg.bev_channels == "basic"
    assert task.loss_names == ("total", "out", "brake")  # no feature, segmentation or command term is computed
    with pytest.raises(ValueError, match="ablation"):
        LbcTrainConfig(ablation="cat").resolved()
    with pytest.raises(ValueError, match="basic"):
        StudentTask(LbcTrainConfig(teacher=str(SHIPPED_TEACHERS["full"]), model=SMALL))


def test_the_brake_target_is_the_teachers_probability():
    p = torch.tensor([0.1, 0.5, 0.9])
    at_target = soft_bce(torch.logit(p), p)
    assert torch.all(soft_bce(torch.logit(p) + 0.5, p) > at_target) and torch.all(soft_bce(torch.logit(p) - 0.5, p) > at_target)


def test_cat_gym_train_lbc_has_the_students_flags_and_the_rows_defaults(capsys):
    args = build_parser().parse_args(["train", "lbc", "--data", "somewhere", "--epochs", "3"])
    assert args.kind == "lbc" and args.data == "somewhere" and args.epochs == 3 and args.ablation is None
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "lbc", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--teacher" in help_text and "shipped basic teacher" in help_text and "--coaching" in help_text


def test_a_few_steps_lower_the_lbc_loss(quick_logs):
    torch.manual_seed(0)
    task = StudentTask(LbcTrainConfig(data=str(quick_logs), out="unused", workers=0, model=SMALL))
    batch, losses = few_steps(task)
    assert set(losses[0]) == {"total", "out", "brake"}
    assert losses[-1]["total"] < 0.7 * losses[0]["total"] and losses[-1]["out"] < losses[0]["out"]
    task.close()


@pytest.fixture(scope="module")
def trained(quick_logs, tmp_path_factory):
    out = tmp_path_factory.mktemp("lbc_run")
    cfg = LbcTrainConfig(data=str(quick_logs), out=str(out), epochs=1, samples_per_epoch=64, val_samples=32, batch_size=16, workers=0, model=SMALL)
    return cfg, train_lbc(cfg, progress=False)


def test_a_training_run_writes_an_lbc_checkpoint_that_drives_a_quick_route(trained, tmp_path):
    cfg, summary = trained
    record = summary["history"][0]
    assert {"train_out", "train_brake", "val_ade_m", "val_brake_accuracy"} <= set(record) and "train_seg" not in record
    ckpt = load_checkpoint(f"{cfg.out}/best.pt", kind="lbc")
    assert ckpt["command"].startswith("cat-gym train lbc") and "--ablation lbc" in ckpt["command"]
    model, _ = load_lbc(f"{cfg.out}/best.pt")
    assert model.cfg.encoder_width == SMALL["encoder_width"]
    with pytest.raises(ValueError):
        load_checkpoint(f"{cfg.out}/best.pt", kind="student")  # an lbc run is not a CaT checkpoint
    assert LbcAgent(checkpoint=f"{cfg.out}/best.pt").name == "lbc"
    results = evaluate(EvalConfig(agent="lbc", checkpoint=f"{cfg.out}/best.pt", suite="quick", routes=[0], out=str(tmp_path / "ev"),
                                  agent_kwargs=ONE_ROUTE),
                       progress=False)
    assert results["routes"][0]["status"] in ROUTE_STATUSES and results["routes"][0]["status"] != "failed"


def test_the_training_bench_measures_lbc_beside_the_basic_teacher(quick_logs):
    from cat_gym.training.bench import TrainBenchConfig, run_train_bench

    result = run_train_bench(TrainBenchConfig(kind="lbc", data=str(quick_logs), batches=2, batch_size=8, threads=1, workers=0,
                                              precision="fp32"), progress=False)
    assert result["kind"] == "lbc" and result["samples_per_s"] > 0 and result["model_samples_per_s"] > 0
    assert result["reference"]["bev_channels"] == "basic" and result["gflop_per_sample"] > result["reference"]["gflop_per_sample"] > 0


def test_the_shipped_lbc_checkpoint_drives_a_quick_route_to_its_end(tmp_path):
    """policies/checkpoints/lbc_cpu.pt (results/lbc/README.md) on quick route 3, repetition 0: it completed it when shipped
    (DS 51.5; over the four quick routes DS 29.8, three completed, one timed out)."""
    from baselines.lbc.agent import SHIPPED_CHECKPOINT

    ckpt = load_checkpoint(SHIPPED_CHECKPOINT, kind="lbc")
    assert ckpt["command"].startswith("cat-gym train lbc --data data/train") and "--ablation lbc" in ckpt["command"]
    results = evaluate(EvalConfig(agent="lbc", suite="quick", routes=[3], out=str(tmp_path / "ev"), agent_kwargs=ONE_ROUTE), progress=False)
    record = results["routes"][0]
    assert record["status"] == "completed" and record["rc"] == 100.0, record
    assert results["provenance"]["checkpoint"] == "lbc_cpu.pt"
