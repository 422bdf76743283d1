"""Short real training runs: artifacts, round trip, curriculum, stop and kill."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import ValidationError
from sb3_contrib import TQC
from stable_baselines3.common.save_util import load_from_zip_file

from workflows.envs.config import START_INSIDE_TOP, START_OUTSIDE, RewardSpec
from workflows.files import read_jsonl
from workflows.training.config import CurriculumStage
from workflows.training.envs import make_env
from workflows.training.evaluation import evaluate
from workflows.training.policy import load_policy
from workflows.training.trainer import train

# Trains models with SB3.
pytestmark = pytest.mark.training


class CountingObserver:
    """What watches the evaluation episodes, as the edge would give it (a recording)."""

    def __init__(self) -> None:
        self.opened: list[tuple[dict, int]] = []
        self.closed = False
        self.resets: list[int] = []
        self.steps = 0
        self.ends: list[dict] = []

    @contextlib.contextmanager
    def observe(self, env_kwargs, episodes):
        self.opened.append((env_kwargs, episodes))
        try:
            yield self
        finally:
            self.closed = True

    def on_reset(self, env, episode, seed):
        self.resets.append(episode)

    def on_step(self, env, reward, info):
        self.steps += 1

    def on_episode_end(self, env, result):
        self.ends.append(result)


def test_short_run_produces_every_artifact(tmp_path, tiny_config):
    watcher = CountingObserver()
    config = tiny_config(env_kwargs={"scraper": {"length": 0.12}})
    result = train(config, tmp_path, observe=watcher.observe)
    assert result["end"] == "completed" and result["steps"] == 300
    # Both evaluations (2 episodes each) went to the observer opened for the run, closed at its end.
    assert watcher.opened == [(config.env_kwargs, 2)] and watcher.closed
    assert watcher.resets == [0, 1, 0, 1] and len(watcher.ends) == 4
    assert watcher.steps == sum(end["length"] for end in watcher.ends)
    assert not (tmp_path / "recording.rrd").exists()  # recordings are the edge's to make
    for name in (
        "config.yaml",
        "metrics.jsonl",
        "model_latest.zip",
        "model_best.zip",
        "policy.zip",
        "progress.json",
        "result.json",
    ):
        assert (tmp_path / name).is_file(), name
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    evals = [r for r in read_jsonl(tmp_path / "metrics.jsonl") if r["type"] == "eval"]
    assert [r["steps"] for r in evals] == [150, 300]
    assert all(0.0 <= r["success_rate"] <= 1.0 and r["episodes"] == 2 for r in evals)
    progress = json.loads((tmp_path / "progress.json").read_text())
    assert progress["state"] == "completed" and progress["steps"] == 300 and progress["stage"] == "main"
    assert yaml.safe_load((tmp_path / "config.yaml").read_text())["hyperparams"]["net_arch"] == [32, 32]
    assert (tmp_path / "policy.zip").stat().st_size < 5 * 1024 * 1024
    assert result["kept_policy"] is None  # eval.final_episodes is 0 unless asked for


def test_the_kept_policy_is_measured_on_fresh_episodes_when_training_ends(tmp_path, tiny_config):
    # Stopping on the best evaluation (issue 14, item 5): the run keeps its best evaluation's policy,
    # and says how that file does on episodes the choice never saw.
    result = train(tiny_config(seed=3, eval={"every": 150, "episodes": 2, "final_episodes": 3}), tmp_path)
    records = read_jsonl(tmp_path / "metrics.jsonl")
    evals = [r for r in records if r["type"] == "eval"]
    (final,) = [r for r in records if r["type"] == "final_eval"]
    assert records.index(final) > records.index(evals[-1])  # after the training
    assert final["episodes"] == 3 and final["seed"] == 50_000 and final["stage"] == "main"
    best = max(evals, key=lambda r: (r["success_rate"], r["goal_rate"], r["mean_return"]))
    assert final["kept_steps"] == best["steps"]
    env = make_env("scrapelab/PandaScrape-v0").env
    again = evaluate(load_policy(tmp_path / "policy.zip").for_env(env), env, episodes=3, seed=50_000)
    assert again.mean_return == pytest.approx(final["mean_return"], rel=1e-6)
    assert again.success_rate == final["success_rate"]
    assert result["kept_policy"] == {
        "success_rate": final["success_rate"],
        "goal_rate": final["goal_rate"],
        "over_limit": final["over_limit"],
        "episodes": 3,
        "seed": 50_000,
        "peak_force_n": final["peak_force_n"],
        "kept_steps": best["steps"],
    }
    assert json.loads((tmp_path / "result.json").read_text())["kept_policy"] == result["kept_policy"]


def test_saved_policy_reproduces_its_evaluation_and_runs_on_other_geometry(tmp_path, tiny_config):
    train(tiny_config(seed=3), tmp_path)
    evals = [r for r in read_jsonl(tmp_path / "metrics.jsonl") if r["type"] == "eval"]
    # The best evaluation (success within the force limits, goals reached, then return, the first of
    # equals): what policy.zip holds.
    best = max(evals, key=lambda r: (r["success_rate"], r["goal_rate"], r["mean_return"]))
    policy = load_policy(tmp_path / "policy.zip")
    assert policy.manifest["algo"] == "tqc"
    env = make_env("scrapelab/PandaScrape-v0").env
    again = evaluate(policy.for_env(env), env, episodes=2)
    assert again.mean_return == pytest.approx(best["mean_return"], rel=1e-6)
    assert again.success_rate == best["success_rate"]
    checkpoint = load_policy(tmp_path / "model_best.zip")
    from_checkpoint = evaluate(checkpoint.for_env(env), env, episodes=2)
    assert from_checkpoint.mean_return == pytest.approx(best["mean_return"], rel=1e-5)
    other = make_env(
        "scrapelab/PandaScrape-v0", {"vial": {"inner_radius": 0.01, "height": 0.05}, "scraper": {"length": 0.14}}
    ).env
    result = evaluate(policy.for_env(other), other, episodes=2)
    assert result.episodes == 2 and np.isfinite(result.mean_return)


def test_curriculum_promotes_on_success_threshold_and_on_budget(tmp_path, tiny_config):
    stages = [
        {"name": "top", "start": START_INSIDE_TOP.model_dump(), "max_steps": 300, "promote_at": 0.0},
        {"name": "outside", "start": START_OUTSIDE.model_dump(), "max_steps": 150},
    ]
    result = train(tiny_config(curriculum=stages), tmp_path)
    records = read_jsonl(tmp_path / "metrics.jsonl")
    ends = [(r["stage"], r["reason"], r["steps"]) for r in records if r["type"] == "stage_end"]
    # The first stage promotes at its first evaluation; the second gets its own 150 steps plus the
    # 150 the first left unused, so the run spends its whole budget.
    assert ends == [("top", "promoted", 150), ("outside", "budget", 450)]
    starts = [(r["stage"], r["steps"]) for r in records if r["type"] == "stage"]
    assert starts == [("top", 0), ("outside", 150)]
    evals = [r["stage"] for r in records if r["type"] == "eval"]
    assert evals == ["top", "outside", "outside"]
    assert result["steps"] == 450 and result["final_stage"] == "outside"
    # model_best.zip and policy.zip are judged on the final stage's task.
    assert load_policy(tmp_path / "policy.zip").manifest["steps"] >= 300


def _start_cli_run(tmp_path: Path, steps: int = 100_000) -> subprocess.Popen[str]:
    config = tmp_path / "run.yml"
    config.write_text(
        yaml.safe_dump(
            {
                "preset": "cpu",
                "steps": steps,
                "hyperparams": {"learning_starts": 50, "batch_size": 16, "net_arch": [16, 16]},
                "eval": {"every": 100_000, "episodes": 1},
                "checkpoint_every": 100_000,
                "device": "cpu",
            }
        )
    )
    return subprocess.Popen(
        [sys.executable, "-m", "scrapelab.cli", "train", "--config", str(config), "--out", str(tmp_path / "run")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_steps(run_dir: Path, steps: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if json.loads((run_dir / "progress.json").read_text())["steps"] >= steps:
                return
        except (FileNotFoundError, json.JSONDecodeError):
            pass
        time.sleep(0.2)
    raise AssertionError(f"the run did not reach {steps} steps in {timeout} s")


@pytest.mark.parametrize("how", ["sigterm", "stop_file"])
def test_stop_request_ends_the_run_with_a_loadable_checkpoint(tmp_path, how):
    process = _start_cli_run(tmp_path)
    run_dir = tmp_path / "run"
    try:
        _wait_for_steps(run_dir, 120)
        asked_at = json.loads((run_dir / "progress.json").read_text())["steps"]  # up to a heartbeat (1 s) behind
        if how == "sigterm":
            process.send_signal(signal.SIGTERM)
        else:
            (run_dir / "STOP").touch()
        process.wait(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, process.stderr.read() if process.stderr else ""
    result = json.loads((run_dir / "result.json").read_text())
    assert result["end"] == "stopped" and result["steps"] < 100_000
    # The stop is seen at the next step: the run went on for at most the steps of a progress heartbeat.
    assert result["steps"] - asked_at < 1_000, (asked_at, result["steps"])
    assert result["stop_reason"] == ("signal SIGTERM" if how == "sigterm" else "stop requested")
    policy = load_policy(run_dir / "model_latest.zip")
    assert policy.manifest["steps"] == result["steps"]
    assert json.loads((run_dir / "progress.json").read_text())["state"] == "stopped"


SAVER = """
import sys, gymnasium as gym
from pathlib import Path
from sb3_contrib import TQC
from stable_baselines3 import HerReplayBuffer
from workflows.training.artifacts import save_model_atomically
from workflows.training.envs import make_env
env = make_env("scrapelab/PandaScrape-v0")
model = TQC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={"copy_info_dict": True}, policy_kwargs={"net_arch": [256, 256]}, device="cpu")
target = Path(sys.argv[1])
save_model_atomically(model, target)
print("ready", flush=True)
while True:
    save_model_atomically(model, target)
"""


def test_sigkill_during_a_save_still_leaves_a_loadable_model(tmp_path):
    target = tmp_path / "model_latest.zip"
    rng = np.random.default_rng(0)
    env = make_env("scrapelab/PandaScrape-v0")
    for _ in range(4):
        process = subprocess.Popen([sys.executable, "-c", SAVER, str(target)], stdout=subprocess.PIPE, text=True)
        assert process.stdout is not None and process.stdout.readline().strip() == "ready"
        time.sleep(float(rng.uniform(0.05, 0.6)))  # somewhere in the middle of a save, most likely
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        model = TQC.load(target, env=env, device="cpu")
        assert model.policy is not None


def test_a_stage_can_decay_its_learning_rate_to_settle(tmp_path, tiny_config):
    # Experiment II's steadying: the final stage starts at the run's rate and decays linearly to
    # learning_rate_end by the end of its budget; the rate in use is in every evaluation record.
    stages = [
        {"name": "top", "start": START_INSIDE_TOP.model_dump(), "max_steps": 150},
        {"name": "outside", "start": START_OUTSIDE.model_dump(), "max_steps": 300, "learning_rate_end": 1e-5},
    ]
    train(tiny_config(curriculum=stages), tmp_path)
    rates = [
        (r["stage"], r["steps"], r["learning_rate"])
        for r in read_jsonl(tmp_path / "metrics.jsonl")
        if r["type"] == "eval"
    ]
    assert [(stage, steps) for stage, steps, _ in rates] == [("top", 150), ("outside", 300), ("outside", 450)]
    assert rates[0][2] == pytest.approx(1e-3)  # the first stage keeps the run's rate
    assert rates[1][2] == pytest.approx(1e-3 + (1e-5 - 1e-3) * 150 / 300)  # half-way through the stage
    assert rates[2][2] == pytest.approx(1e-5)
    _, params, _ = load_from_zip_file(tmp_path / "model_latest.zip", device="cpu")
    assert params["actor.optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-5)  # the last update's


def test_every_stage_and_evaluation_says_the_entropy_coefficient_in_use(tmp_path, tiny_config):
    # What TQC's automatic entropy coefficient (its exploration noise) was when a stage began and at
    # each evaluation: what one reads to tell whether a new stage is explored with little noise.
    stages = [
        {"name": "top", "start": START_INSIDE_TOP.model_dump(), "max_steps": 150},
        {"name": "outside", "start": START_OUTSIDE.model_dump(), "max_steps": 150},
    ]
    train(tiny_config(curriculum=stages), tmp_path)
    records = read_jsonl(tmp_path / "metrics.jsonl")
    starts = {r["stage"]: r["ent_coef"] for r in records if r["type"] == "stage"}
    ends = {r["stage"]: r["ent_coef"] for r in records if r["type"] == "eval"}
    assert starts["top"] == pytest.approx(1.0)  # SB3's 'auto' starts at 1
    assert ends["top"] < 0.99  # it fell while the first stage learnt
    assert starts["outside"] == pytest.approx(ends["top"], rel=0.05)  # carried on into the next stage
    assert ends["outside"] < starts["outside"]


def test_a_stage_learning_rate_end_is_validated():
    with pytest.raises(ValidationError, match="learning_rate_end"):
        CurriculumStage(name="s", start=START_OUTSIDE, max_steps=10, learning_rate_end=2.0)


def test_a_stage_can_change_the_reward_and_relabels_what_came_before(tmp_path, tiny_config):
    # Learn contact with the paper's reward, then tighten to the force band: HER relabels the
    # transitions stored under the first reward with the second, so their infos must carry the force.
    stages = [
        {"name": "contact", "start": START_INSIDE_TOP.model_dump(), "max_steps": 150},
        {"name": "band", "start": START_INSIDE_TOP.model_dump(), "max_steps": 150, "reward": {"variant": "force_band"}},
    ]
    result = train(tiny_config(curriculum=stages), tmp_path)
    assert result["end"] == "completed" and result["steps"] == 300
    ends = [(r["stage"], r["reason"]) for r in read_jsonl(tmp_path / "metrics.jsonl") if r["type"] == "stage_end"]
    assert ends == [("contact", "budget"), ("band", "budget")]


def test_set_reward_changes_the_reward_of_a_stored_transition():
    env = make_env("scrapelab/PandaScrape-v0", for_training=True)
    env.reset(seed=0)
    for _ in range(4):  # into the wall at full speed: a hard press
        obs, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
    assert np.linalg.norm(info["force"]) > 20.0  # kept for a later stage's reward
    paper = env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    env.set_reward(RewardSpec(variant="force_band"))
    band = env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert band < paper - 5.0  # the limit's penalty, on the same stored transition
    env.close()
