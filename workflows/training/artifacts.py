"""What is particular to stable-baselines3 among a run's files: a model saved atomically.

Every other run file (JSON, JSON lines, plots) is written and read through :mod:`workflows.files`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from workflows.files import write_atomically

if TYPE_CHECKING:  # only a type: importing this module must not load torch (the web process uses it)
    from stable_baselines3.common.base_class import BaseAlgorithm


def save_model_atomically(model: BaseAlgorithm, path: Path) -> None:
    """``model.save`` to a temporary zip next to ``path``, then rename it over ``path``: a run killed
    mid-save keeps the previous complete model."""
    write_atomically(path, model.save, suffix=".zip")
