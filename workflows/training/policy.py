"""A trained policy for deployment: the actor network alone, with what it needs to read observations.

``policy.zip`` holds ``manifest.json`` (algorithm, env id and parameters, the observation scaling)
and ``actor.pt`` (the actor's weights and the policy's constructor parameters). Critics, optimisers
and the replay buffer are left out, which keeps a shipped policy small.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from sb3_contrib import TQC
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm

from workflows.envs.config import VialSpec
from workflows.envs.world import floor_centre
from workflows.files import write_atomically
from workflows.policies import DEFAULT_POLICY as DEFAULT_POLICY  # re-exported
from workflows.training.config import Algo, TrainConfig
from workflows.training.envs import POSITION_SCALE, agent_origin, make_env, to_agent_observation

FORMAT = "scrapelab-policy/1"
_POLICY_CLASSES = {Algo.tqc: TQC.policy_aliases["MultiInputPolicy"], Algo.sac: SAC.policy_aliases["MultiInputPolicy"]}


def export_policy(model: BaseAlgorithm, config: TrainConfig, path: Path) -> None:
    """Write the actor and its manifest to ``path`` (atomically)."""
    policy = model.policy
    buffer = io.BytesIO()
    torch.save({"actor": policy.actor.state_dict(), "data": policy._get_constructor_parameters()}, buffer)  # type: ignore[operator, union-attr]
    manifest = _manifest(config, int(model.num_timesteps))

    def write(tmp: str) -> None:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("manifest.json", json.dumps(manifest, indent=2))
            archive.writestr("actor.pt", buffer.getvalue())

    write_atomically(path, write, suffix=".zip")


def _manifest(config: TrainConfig, steps: int) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "algo": config.algo.value,
        "env_id": config.env_id,
        "env_kwargs": config.env_kwargs,
        "position_scale": POSITION_SCALE,
        "steps": steps,
        "seed": config.seed,
        "preset": config.preset,
    }


class DeployedPolicy:
    """A loaded ``policy.zip``; ``predict`` takes the environment's own observations (metres).

    Positions are measured from the floor centre of the vial in use: :meth:`for_env` points the
    policy at another geometry (another vial or scraper, as in the paper's real-robot tests).
    """

    def __init__(self, manifest: dict[str, Any], policy: Any, origin: np.ndarray) -> None:
        self.manifest = manifest
        self.policy = policy
        self.origin = origin

    def for_env(self, env: gym.Env) -> DeployedPolicy:
        self.origin = agent_origin(env)
        return self

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        action, _ = self.policy.predict(to_agent_observation(observation, self.origin), deterministic=deterministic)
        return action, None


def load_policy(path: Path, device: str = "auto") -> DeployedPolicy:
    """Load a ``policy.zip``; raises ValueError with what is wrong if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no policy file at {path}")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            if "manifest.json" not in names and (path.parent / "config.yaml").exists():
                return _load_checkpoint(path, device)
            manifest = json.loads(archive.read("manifest.json"))
            blob = archive.read("actor.pt")
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as err:
        raise ValueError(
            f"{path} is not a scrapelab policy file (policy.zip) nor a checkpoint of a run directory: {err}"
        ) from err
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: unsupported policy format {manifest.get('format')!r}, expected {FORMAT}")
    saved = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=False)
    policy_class = _POLICY_CLASSES[Algo(manifest["algo"])]
    policy = policy_class(**saved["data"])
    policy.actor.load_state_dict(saved["actor"])  # type: ignore[union-attr]
    policy.set_training_mode(False)
    if device == "cuda" or (device == "auto" and torch.cuda.is_available()):
        policy = policy.to(torch.device("cuda"))
    return DeployedPolicy(manifest, policy, _origin(manifest))


def _origin(manifest: dict[str, Any]) -> np.ndarray:
    vial = VialSpec.model_validate((manifest.get("env_kwargs") or {}).get("vial", {}))
    return floor_centre(vial).astype(np.float32)


def _load_checkpoint(path: Path, device: str) -> DeployedPolicy:
    """A full model checkpoint (model_best.zip, model_latest.zip) of a run directory."""
    config = TrainConfig.model_validate(yaml.safe_load((path.parent / "config.yaml").read_text()))
    # HerReplayBuffer needs an env to rebuild the model; it is only used for spaces here.
    env = make_env(config.env_id, config.env_kwargs)
    algorithm: type[TQC] | type[SAC] = TQC if config.algo is Algo.tqc else SAC
    model = algorithm.load(path, env=env, device=device)
    env.close()
    manifest = _manifest(config, int(model.num_timesteps))
    return DeployedPolicy(manifest, model, _origin(manifest))
