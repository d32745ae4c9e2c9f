"""The behaviour-cloning baseline: the teacher's BC task with the camera model, its flags, a few
steps, a training run, its checkpoint and the ``bc`` agent."""

from __future__ import annotations

import pytest
import torch

from baselines.bc.agent import BcAgent, load_bc
from baselines.bc.train import BcTask, BcTrainConfig, train_bc
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.cli import build_parser
from cat_gym.criteria.scoring import ROUTE_STATUSES
from cat_gym.training.common import load_checkpoint
from policies.student.model import PooledProjection
from conftest import few_steps

SMALL = {"encoder_width": 8, "heads": 2, "points": 2}

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ONE_ROUTE = {"forward_batch": 1}
"""One route is driven: forward passes of one sample rather than the lockstep batch of 16 (a 16th of the work)."""


def test_bc_is_the_camera_model_on_the_experts_labels_without_a_teacher():
    task = BcTask(BcTrainConfig(model=SMALL))
    model = task.build_model()
    assert task.kind == "bc" and not hasattr(task, "teacher")
    assert all(isinstance(level, PooledProjection) for level in model.levels)  # CILRS-like: no alignment by default
    assert task.model_cfg.dataset_settings()["observation"] == "student"  # cameras only: no BEV is rendered
    assert BcTask(BcTrainConfig(alignment=True, model=SMALL)).model_cfg.alignment is True
    with pytest.raises(ValueError, match="unknown student setting"):
        BcTrainConfig(model={"wheels": 4}).resolved()
    args = build_parser().parse_args(["train", "bc", "--alignment", "--epochs", "2"])
    assert args.kind == "bc" and args.alignment is True and args.epochs == 2


def test_a_few_steps_lower_the_bc_loss(quick_logs):
    torch.manual_seed(0)
    task = BcTask(BcTrainConfig(data=str(quick_logs), out="unused", workers=0, model=SMALL))
    batch, losses = few_steps(task)
    assert "bev" not in batch and "rgb_front" in batch
    assert losses[-1]["total"] < 0.7 * losses[0]["total"] and losses[-1]["first_pass"] < losses[0]["first_pass"]
    task.close()


def test_a_bc_run_writes_a_checkpoint_that_drives_a_quick_route(quick_logs, tmp_path):
    cfg = BcTrainConfig(data=str(quick_logs), out=str(tmp_path / "run"), epochs=1, samples_per_epoch=64, val_samples=32, batch_size=16,
                        workers=0, model=SMALL)
    summary = train_bc(cfg, progress=False)
    assert {"train_first_pass", "train_refine", "train_brake", "val_ade_m", "val_brake_accuracy"} <= set(summary["history"][0])
    ckpt = load_checkpoint(f"{cfg.out}/best.pt", kind="bc")
    assert ckpt["command"].startswith("cat-gym train bc")
    model, _ = load_bc(f"{cfg.out}/best.pt")
    assert model.cfg.alignment is False and BcAgent(checkpoint=f"{cfg.out}/best.pt").name == "bc"
    results = evaluate(EvalConfig(agent="bc", checkpoint=f"{cfg.out}/best.pt", suite="quick", routes=[0], out=str(tmp_path / "ev"),
                                  agent_kwargs=ONE_ROUTE),
                       progress=False)
    assert results["routes"][0]["status"] in ROUTE_STATUSES and results["routes"][0]["status"] != "failed"


def test_the_training_bench_measures_bc_beside_the_aligned_model(quick_logs):
    from cat_gym.training.bench import TrainBenchConfig, run_train_bench

    result = run_train_bench(TrainBenchConfig(kind="bc", data=str(quick_logs), batches=2, batch_size=8, threads=1, workers=0,
                                              precision="fp32"), progress=False)
    assert result["kind"] == "bc" and result["samples_per_s"] > 0 and result["model_samples_per_s"] > 0
    assert "with the IPM alignment" in result["reference"]["model"]
    # the alignment's deformable attention costs arithmetic the pooled model does not have
    assert result["reference"]["gflop_per_sample"] > result["gflop_per_sample"] > 0
    assert result["command"].startswith("cat-gym bench --train bc --preset cpu")


def test_the_shipped_bc_checkpoint_drives_a_quick_route_to_its_end(tmp_path):
    """policies/checkpoints/bc_cpu.pt (results/bc/README.md) on quick route 3, repetition 0: it completed it when shipped
    (DS 22.0; over the four quick routes DS 13.4, three completed, one timed out)."""
    from baselines.bc.agent import SHIPPED_CHECKPOINT

    ckpt = load_checkpoint(SHIPPED_CHECKPOINT, kind="bc")
    assert ckpt["command"].startswith("cat-gym train bc --data data/train") and ckpt["model_config"]["alignment"] is False
    results = evaluate(EvalConfig(agent="bc", suite="quick", routes=[3], out=str(tmp_path / "ev"), agent_kwargs=ONE_ROUTE), progress=False)
    record = results["routes"][0]
    assert record["status"] == "completed" and record["rc"] == 100.0, record
    assert results["provenance"]["checkpoint"] == "bc_cpu.pt"
