"""The policy shipped in the repository works out of the box."""

from workflows.training.envs import make_env
from workflows.training.evaluation import evaluate
from workflows.training.policy import DEFAULT_POLICY, load_policy


def test_shipped_policy_is_small_and_solves_experiment_one_by_the_papers_criterion():
    """The paper's success (the goal reached in contact) on Experiment I. Force is not counted here:
    the default policy presses far over 20 N, so its success within the limits is what the evaluation
    reports as ``success_rate``, and it is not this."""
    assert DEFAULT_POLICY.stat().st_size < 5 * 1024 * 1024
    policy = load_policy(DEFAULT_POLICY)
    assert policy.manifest["algo"] == "tqc" and policy.manifest["env_id"] == "scrapelab/PandaScrape-v0"
    env = make_env("scrapelab/PandaScrape-v0").env
    result = evaluate(policy.for_env(env), env, episodes=20, seed=777)
    assert result.goal_rate >= 0.95
    assert result.success_rate <= result.goal_rate  # an episode over a limit is not a success
    assert all(e["success"] == (e["reached_goal"] and e["within_limits"]) for e in result.per_episode)
    env.close()
