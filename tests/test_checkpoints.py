"""Every checkpoint loader refuses a truncated, tampered, foreign or wrong-kind file with a clear ValueError."""

import pickle
import zipfile
from pathlib import Path

import pytest
import torch

from cat_gym.training.common import atomic_torch_save, load_checkpoint, make_checkpoint, weights_digest
from cat_gym.training.teacher import TeacherTrainConfig, train_teacher
from policies.teacher import Teacher, TeacherConfig
from policies.teacher_agent import TeacherAgent, load_teacher

TINY = {"base_width": 8, "hidden_dim": 32, "speed_dim": 8, "goal_dim": 8, "command_dim": 4, "cast_hidden": 16, "refine_iterations": 2}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    cfg = TeacherConfig.from_preset("cpu", "full", **TINY)
    torch.manual_seed(0)
    return atomic_torch_save(make_checkpoint("teacher", Teacher(cfg), cfg.as_dict()), tmp_path_factory.mktemp("ckpt") / "good.pt")


def _bad_files(good, tmp_path) -> dict[str, tuple[str, str]]:
    """name -> (path, what the error must say)."""
    raw = good.read_bytes()
    ckpt = torch.load(good, weights_only=True)
    out = {}

    def write(name, data):
        path = tmp_path / f"{name}.pt"
        path.write_bytes(data) if isinstance(data, bytes) else torch.save(data, path)
        return str(path)

    out["truncated"] = (write("truncated", raw[: len(raw) // 2]), "not a readable")
    out["empty"] = (write("empty", b""), "not a readable")
    out["random bytes"] = (write("random", bytes(range(256)) * 40), "not a readable")
    tampered = dict(ckpt, model={k: v.clone() for k, v in ckpt["model"].items()})
    first = next(k for k, v in tampered["model"].items() if v.dtype.is_floating_point)
    tampered["model"][first].add_(0.01)
    out["weights changed"] = (write("tampered", tampered), "digest")
    # bytes of a tensor changed inside the zip, the archive otherwise intact
    src = zipfile.ZipFile(good)
    path = tmp_path / "flipped.pt"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if "/data/" in info.filename and len(data) > 64:
                data = data[:32] + bytes(b ^ 0xFF for b in data[32:40]) + data[40:]
            dst.writestr(info, data)
    out["tensor bytes flipped"] = (str(path), "digest|not a readable")
    out["wrong kind"] = (write("kind", dict(ckpt, kind="student")), "'student' model, not a 'teacher'")
    out["other version"] = (write("version", dict(ckpt, version=99)), "version 99")
    out["plain state dict"] = (write("plain", ckpt["model"]), "not a cat-gym checkpoint")
    out["no weights"] = (write("noweights", {k: v for k, v in ckpt.items() if k != "model"}), "without its model weights")
    reshaped = dict(ckpt, model_config=dict(ckpt["model_config"], base_width=16))
    out["weights of another model"] = (write("reshaped", reshaped), "do not fit")
    junk_config = dict(ckpt, model_config=dict(ckpt["model_config"], colour="blue"))
    out["unknown config key"] = (write("junk", junk_config), "do not fit")
    evil = tmp_path / "pickled.pt"
    evil.write_bytes(pickle.dumps({"format": "cat-gym checkpoint", "payload": print}))
    out["pickled objects"] = (str(evil), "not a readable")
    return out


def test_the_teacher_loaders_refuse_every_bad_file(good, tmp_path):
    model, ckpt = load_teacher(good)
    assert ckpt["weights_sha256"] == weights_digest(model.state_dict())
    for name, (path, says) in _bad_files(good, tmp_path).items():
        for loader in (load_teacher, lambda p: TeacherAgent(checkpoint=p)):
            with pytest.raises(ValueError, match=says) as caught:
                loader(path)
            assert str(path) in str(caught.value), f"{name}: the error should name the file"
    with pytest.raises(FileNotFoundError):
        load_teacher(tmp_path / "missing.pt")


def test_training_refuses_a_bad_init_or_resume_checkpoint(good, tmp_path):
    from cat_gym.training.teacher import TeacherTask
    from cat_gym.training.trainer import Trainer

    bad = _bad_files(good, tmp_path)
    trainer = Trainer(TeacherTask(TeacherTrainConfig(data="unused", out=str(tmp_path / "run"), model=TINY)), progress=False)
    model = trainer.task.build_model()
    optimizer = torch.optim.Adam(model.parameters())
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, 1)
    trainer._initialise(model, str(good))  # a good one starts the run
    for name in ("truncated", "tensor bytes flipped", "weights changed", "wrong kind", "plain state dict", "no weights"):
        path, says = bad[name]
        with pytest.raises(ValueError, match=says):
            trainer._initialise(model, path)
        out = tmp_path / f"run_{name.replace(' ', '_')}"
        out.mkdir()
        (out / "last.pt").write_bytes(Path(path).read_bytes())
        with pytest.raises(ValueError, match=says):
            trainer._resume(model, optimizer, scheduler, {"hash": "x"}, out)
    with pytest.raises(ValueError, match="another teacher model"):
        trainer._initialise(model, bad["weights of another model"][0])


def test_recorded_paths_hold_no_machines_folders(tmp_path):
    """A file inside the project is shown relative to its root whatever the working folder; one outside as given, or by name."""
    from cat_gym.files import PROJECT_ROOT, shown_path

    shipped = PROJECT_ROOT / "policies" / "checkpoints" / "teacher_cpu_full.pt"
    assert shown_path(shipped) == "policies/checkpoints/teacher_cpu_full.pt"
    assert shown_path(str(shipped), outside="name") == "policies/checkpoints/teacher_cpu_full.pt"
    outside = tmp_path / "run" / "best.pt"
    assert shown_path(outside) == str(outside) and shown_path(outside, outside="name") == "best.pt"
    with pytest.raises(ValueError, match="outside"):
        shown_path(outside, outside="relative")
