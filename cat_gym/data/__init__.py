"""Scene-log datasets (DESIGN section 8): ``scene_log`` writes and reads the HDF5 logs,
``dataset`` renders observations from them for training.

``SceneLogDataset`` and ``split_by_route`` import torch on first use, so that
collection workers that only write logs do not pay for it.
"""

from cat_gym.data.scene_log import SceneLog, SceneLogWriter

__all__ = ["SceneLog", "SceneLogDataset", "SceneLogWriter", "split_by_route"]


def __getattr__(name: str):
    if name in ("SceneLogDataset", "split_by_route"):
        from cat_gym.data import dataset

        return getattr(dataset, name)
    raise AttributeError(f"module 'cat_gym.data' has no attribute {name!r}")
