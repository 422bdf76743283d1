"""The policy shipped in the repository works out of the box."""

from workflows.training.envs import make_env
from workflows.training.evaluation import evaluate
from workflows.training.policy import DEFAULT_POLICY, load_policy


def test_shipped_policy_is_small_and_solves_experiment_one():
    assert DEFAULT_POLICY.stat().st_size < 5 * 1024 * 1024
    policy = load_policy(DEFAULT_POLICY)
    assert policy.manifest["algo"] == "tqc" and policy.manifest["env_id"] == "scrapelab/PandaScrape-v0"
    env = make_env("scrapelab/PandaScrape-v0").env
    result = evaluate(policy.for_env(env), env, episodes=20, seed=777)
    assert result.success_rate >= 0.95
    env.close()
