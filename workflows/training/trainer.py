"""One training run: TQC or SAC with hindsight experience replay, stage by stage, supervised.

A run directory holds ``config.yaml``, ``metrics.jsonl`` (evaluations and stage changes as they
come), ``tb/`` (TensorBoard), ``progress.json`` (heartbeat), ``model_latest.zip``, ``model_best.zip``,
``policy.zip`` (the policy network alone, for deployment) and ``result.json`` at the end.

What watches the periodic evaluations' episodes (the edge's: ``recording.rrd`` in the run
directory, and the live viewer) is given as ``observe``; without it a run records none.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml
from sb3_contrib import TQC
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from workflows.files import append_jsonl, atomic_write_json, atomic_write_text
from workflows.training.artifacts import save_model_atomically
from workflows.training.config import Algo, CurriculumStage, TrainConfig
from workflows.training.envs import GoalScaling, make_env
from workflows.training.evaluation import EpisodeObserver, ObserveEvaluation, evaluate
from workflows.training.policy import export_policy, load_policy
from workflows.training.supervision import Reporter, StopFlag, SupervisionCallback

logger = logging.getLogger(__name__)

# The first seed of the kept policy's final evaluation: far from the periodic evaluations' (10,000 on),
# as `scrapelab evaluate --seed 50000` in docs/results.md.
FINAL_EVAL_SEED = 50_000
KEPT_POLICY_FIELDS = ("success_rate", "goal_rate", "over_limit", "episodes", "seed", "peak_force_n", "kept_steps")

ALGORITHMS: dict[Algo, type[TQC] | type[SAC]] = {Algo.tqc: TQC, Algo.sac: SAC}
ACTIVATIONS = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "elu": torch.nn.ELU}


@dataclass(frozen=True)
class StageLearningRate:
    """A stage's learning rate as stable-baselines3 asks for it (``lr_schedule(progress_remaining)``),
    constant, or linear from ``start`` to ``end`` over the stage's steps.

    SB3 measures progress over one ``learn()`` call continued from ``num_timesteps``
    (``1 - num_timesteps / last_step``), so the step is recovered from it. A plain class, not a
    closure: SB3 pickles the schedule with the model.
    """

    start: float
    end: float | None
    first_step: int
    last_step: int

    def __call__(self, progress_remaining: float) -> float:
        if self.end is None or self.last_step <= self.first_step:
            return self.start
        step = (1.0 - progress_remaining) * self.last_step
        done = min(max((step - self.first_step) / (self.last_step - self.first_step), 0.0), 1.0)
        return self.start + (self.end - self.start) * done


def entropy_coefficient(model: BaseAlgorithm) -> float | None:
    """The entropy coefficient SAC/TQC use now (learnt when 'auto'), or None for another algorithm."""
    log_coef = getattr(model, "log_ent_coef", None)
    if log_coef is not None:
        return round(float(torch.exp(log_coef.detach()).item()), 6)
    fixed = getattr(model, "ent_coef_tensor", None)
    return None if fixed is None else round(float(fixed.item()), 6)


def build_model(config: TrainConfig, env: GoalScaling, tensorboard_dir: Path | None) -> BaseAlgorithm:
    hp = config.hyperparams
    policy_kwargs: dict[str, Any] = {"net_arch": list(hp.net_arch), "activation_fn": ACTIVATIONS[hp.activation]}
    extra: dict[str, Any] = {}
    if config.algo is Algo.tqc:
        policy_kwargs.update(n_quantiles=hp.n_quantiles, n_critics=hp.n_critics)
        extra["top_quantiles_to_drop_per_net"] = hp.top_quantiles_to_drop_per_net
    return ALGORITHMS[config.algo](
        "MultiInputPolicy",
        env,
        learning_rate=hp.learning_rate,
        buffer_size=hp.buffer_size,
        batch_size=hp.batch_size,
        gamma=hp.gamma,
        tau=hp.tau,
        learning_starts=hp.learning_starts,
        train_freq=hp.train_freq,
        gradient_steps=hp.gradient_steps,
        ent_coef=hp.ent_coef,
        target_entropy=hp.target_entropy,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={
            "n_sampled_goal": hp.n_sampled_goal,
            "goal_selection_strategy": hp.goal_selection_strategy,
            # The contact and vial terms of the reward travel in info (see Scrape.compute_reward).
            "copy_info_dict": True,
        },
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(tensorboard_dir) if tensorboard_dir else None,
        seed=config.seed,
        device=config.device,
        verbose=0,
        **extra,
    )


class EvaluationCallback(BaseCallback):
    """Every ``every`` steps: evaluate, log (metrics.jsonl and TensorBoard), keep the best model,
    and end the stage when its promotion threshold is reached."""

    def __init__(self, run: TrainingRun) -> None:
        super().__init__()
        self.run = run
        self.promoted = False
        self._next_eval = 0

    def begin_stage(self, stage: CurriculumStage, now: int) -> None:
        self.promoted = False
        self._next_eval = now + self.run.config.eval.every

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next_eval:
            return True
        self._next_eval += self.run.config.eval.every
        record = self.run.evaluate_now(self.model)
        self.logger.record("eval/success_rate", record["success_rate"])
        self.logger.record("eval/goal_rate", record["goal_rate"])
        self.logger.record("eval/mean_return", record["mean_return"])
        self.logger.record("eval/stage", self.run.stage_index)
        self.logger.dump(self.num_timesteps)
        # The curriculum moves on as the paper's does: on the goal reached in contact (goal_rate),
        # force not counted; what a run reports as its success counts force (success_rate).
        threshold = self.run.current_stage.promote_at
        if threshold is not None and record["goal_rate"] >= threshold:
            self.promoted = True
            return False
        return True


class TrainingRun:
    """Runs a TrainConfig into a run directory; ``run()`` returns the final result record."""

    def __init__(
        self,
        config: TrainConfig,
        run_dir: Path,
        reporter: Reporter | None = None,
        stop: StopFlag | None = None,
        observe: ObserveEvaluation | None = None,
    ) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.reporter = reporter
        self.stop = stop or StopFlag(self.run_dir / "STOP")
        self.observe = observe
        self.stages = config.stages()
        self.stage_index = 0
        self.best_success = -1.0
        self.best_goal_rate = -1.0
        self.best_return = -math.inf
        self.metrics_path = self.run_dir / "metrics.jsonl"
        self.eval_observer: EpisodeObserver | None = None
        self._started = time.monotonic()

    @property
    def current_stage(self) -> CurriculumStage:
        return self.stages[self.stage_index]

    def evaluate_now(self, model: BaseAlgorithm) -> dict[str, Any]:
        result = evaluate(model, self.eval_env, self.config.eval.episodes, observer=self.eval_observer)
        record = {
            "type": "eval",
            "steps": int(model.num_timesteps),
            "wall_s": round(time.monotonic() - self._started, 2),
            "stage": self.current_stage.name,
            "learning_rate": float(model.lr_schedule(1.0 - model.num_timesteps / model._total_timesteps)),
            "ent_coef": entropy_coefficient(model),
            **result.as_dict(),
        }
        append_jsonl(self.metrics_path, record)
        # Best: the highest success within the force limits; among equal, the most goals reached
        # (the paper's success); then the highest return (with the force-band reward, the policy that
        # reaches the goal pressing least).
        ranked = (result.success_rate, result.goal_rate, result.mean_return)
        if ranked > (self.best_success, self.best_goal_rate, self.best_return):
            self.best_success, self.best_goal_rate, self.best_return = ranked
            save_model_atomically(model, self.run_dir / "model_best.zip")
            export_policy(model, self.config, self.run_dir / "policy.zip")
        return record

    def evaluate_kept_policy(self, model: BaseAlgorithm) -> dict[str, Any] | None:
        """The kept policy (``policy.zip``, the best evaluation's) on ``eval.final_episodes`` fresh
        episodes of the final stage's task: what the run delivers, measured apart from the periodic
        evaluations that chose it (their best of many is flattered by the choice)."""
        episodes = self.config.eval.final_episodes
        path = self.run_dir / "policy.zip"
        if not episodes or not path.exists():
            return None
        policy = load_policy(path, device=self.config.device)
        env = self.eval_env.env  # the deployed policy scales observations itself
        result = evaluate(policy.for_env(env), env, episodes, seed=FINAL_EVAL_SEED)
        record = {
            "type": "final_eval",
            "steps": int(model.num_timesteps),
            "kept_steps": int(policy.manifest.get("steps") or 0),
            "wall_s": round(time.monotonic() - self._started, 2),
            "stage": self.current_stage.name,
            "seed": FINAL_EVAL_SEED,
            **result.as_dict(),
        }
        append_jsonl(self.metrics_path, record)
        return record

    def run(self) -> dict[str, Any]:
        config = self.config
        atomic_write_text(self.run_dir / "config.yaml", yaml.safe_dump(json.loads(config.model_dump_json())))
        first = self.stages[0].start
        env = make_env(config.env_id, config.env_kwargs, first, for_training=True)
        self.eval_env = make_env(config.env_id, config.env_kwargs, first)
        model = build_model(config, env, self.run_dir / "tb")
        with self._observing() as observer:
            self.eval_observer = observer
            return self._learn(model, env)

    def _observing(self) -> AbstractContextManager[EpisodeObserver | None]:
        if self.observe is None:
            return contextlib.nullcontext()
        return self.observe(self.config.env_kwargs, self.config.eval.episodes)

    def _learn(self, model: BaseAlgorithm, env: GoalScaling) -> dict[str, Any]:
        config = self.config
        supervision = SupervisionCallback(
            self.run_dir,
            self.stop,
            total_steps=config.total_steps,
            stage=lambda: self.current_stage.name,
            reporter=self.reporter,
            checkpoint_every=config.checkpoint_every,
        )
        evaluation = EvaluationCallback(self)
        end_reason = "completed"
        carried = 0  # budget a stage promoted early did not use goes to the next one
        for index, stage in enumerate(self.stages):
            self.stage_index = index
            env.set_start_region(stage.start)
            self.eval_env.set_start_region(stage.start)
            if stage.reward is not None:
                env.set_reward(stage.reward)
                self.eval_env.set_reward(stage.reward)
            append_jsonl(
                self.metrics_path,
                {
                    "type": "stage",
                    "steps": int(model.num_timesteps),
                    "stage": stage.name,
                    "index": index,
                    "ent_coef": entropy_coefficient(model),
                },
            )
            evaluation.begin_stage(stage, model.num_timesteps)
            # "Best" is judged on the current stage's task: a policy that mastered an easier stage
            # must not keep model_best.zip from the one that does the final task best.
            self.best_success, self.best_goal_rate, self.best_return = -1.0, -1.0, -math.inf
            budget = stage.max_steps + carried
            began = model.num_timesteps
            model.lr_schedule = StageLearningRate(
                stage.learning_rate or config.hyperparams.learning_rate,
                stage.learning_rate_end,
                first_step=began,
                last_step=began + budget,
            )
            model.learn(
                total_timesteps=budget,
                reset_num_timesteps=False,
                callback=[supervision, evaluation],
                tb_log_name="run",
                progress_bar=False,
            )
            if self.stop.is_set():
                end_reason = "stopped"
                break
            carried = max(budget - (model.num_timesteps - began), 0)
            why = "promoted" if evaluation.promoted else "budget"
            append_jsonl(
                self.metrics_path,
                {"type": "stage_end", "steps": int(model.num_timesteps), "stage": stage.name, "reason": why},
            )
        supervision.checkpoint()
        if end_reason == "completed" and not (self.run_dir / "policy.zip").exists():
            self.evaluate_now(model)
        kept = self.evaluate_kept_policy(model) if end_reason == "completed" else None
        result = {
            "end": end_reason,
            "stop_reason": self.stop.reason or None,
            "steps": int(model.num_timesteps),
            "wall_s": round(time.monotonic() - self._started, 2),
            "best_success": self.best_success,
            "final_stage": self.current_stage.name,
            "kept_policy": None if kept is None else {key: kept[key] for key in KEPT_POLICY_FIELDS},
        }
        atomic_write_json(self.run_dir / "result.json", result)
        supervision.beat(state=end_reason)
        env.close()
        self.eval_env.close()
        return result


def train(
    config: TrainConfig,
    run_dir: Path,
    reporter: Reporter | None = None,
    stop: StopFlag | None = None,
    observe: ObserveEvaluation | None = None,
) -> dict[str, Any]:
    """Train ``config`` into ``run_dir``; ``observe`` watches the periodic evaluations (see the module)."""
    return TrainingRun(config, run_dir, reporter, stop, observe).run()
