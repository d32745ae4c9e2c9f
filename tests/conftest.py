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
