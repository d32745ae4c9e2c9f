"""Fixtures shared by the test modules that train and drive learned models."""

from __future__ import annotations

import pytest
import torch

from cat_gym.data.collect import CollectConfig, collect


@pytest.fixture(scope="session")
def quick_logs(tmp_path_factory):
    """Two expert drives in Town02 (quick routes 0 and 1), as scene logs (collected once per session)."""
    out = tmp_path_factory.mktemp("quick_logs")
    summary = collect(CollectConfig(suite="quick", routes=[0, 1], out=str(out), workers=1), progress=False)
    assert summary["routes_written"] == 2
    return out


@pytest.fixture(scope="module")
def one_torch_thread():
    """The trainers' and agents' own setting: beside another busy process two threads ran these models many times slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def few_steps(task, steps: int = 12, size: int = 12) -> tuple[dict, list[dict[str, float]]]:
    """``steps`` Adam steps (lr 1e-3) of a new model of a training ``task`` on one batch of ``size`` samples spread over its
    training set; returns (the batch, each step's loss terms). The caller seeds torch and closes the task."""
    train_set, _, _ = task.datasets()
    batch = torch.utils.data.default_collate([train_set[(0, i)] for i in range(0, len(train_set), len(train_set) // size)][:size])
    model = task.build_model()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(steps):
        loss = task.loss(model, batch, 0)
        optimizer.zero_grad()
        loss["total"].backward()
        optimizer.step()
        losses.append({k: float(v.detach()) for k, v in loss.items()})
    return batch, losses
