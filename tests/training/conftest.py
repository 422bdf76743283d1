from typing import Any

import pytest

from workflows.training.config import build_config


@pytest.fixture
def tiny_config():
    """Real components, tiny budget: a few hundred steps, small networks, short evaluations."""

    def _make(**overrides):
        base: dict[str, Any] = {
            "steps": 300,
            "hyperparams": {"learning_starts": 100, "batch_size": 32, "net_arch": [32, 32], "buffer_size": 5000},
            "eval": {"every": 150, "episodes": 2},
            "checkpoint_every": 100,
            "device": "cpu",
        }
        hyper = {**base.pop("hyperparams"), **overrides.pop("hyperparams", {})}
        return build_config("cpu", {**base, **overrides, "hyperparams": hyper})

    return _make
