"""The reward variants: the paper's stays the default, unchanged; the force band keeps the contact
force in a working band and is as HER-correct as the paper's terms."""

import numpy as np
import pytest
from pydantic import ValidationError

from workflows.envs.config import ForceBandSpec, RewardVariant, TaskSpec
from workflows.envs.task import force_band_term

FORCE_BAND = {"variant": "force_band"}

# Rewards of the trajectory below, recorded at commit f48bb7c (before the force variant existed).
PAPER_REWARDS = [-5.28029, -5.18483, -4.09728, -4.00939, -3.92177, -3.83409, -3.74639, -3.65869, -3.57099]


def press_and_descend(env, seed: int = 0, push: float = 0.05, steps: int = 9):
    """Into the +y wall at full speed for 3 steps, then pressing with ``push`` while going down."""
    obs, _ = env.reset(seed=seed)
    trace = []
    for i in range(steps):
        action = np.array([0.0, 1.0 if i < 3 else push, -0.4], dtype=np.float32)
        obs, reward, _, _, info = env.step(action)
        trace.append((obs, reward, info))
    return trace


def test_the_default_reward_is_the_papers_unchanged(make_env):
    env = make_env()
    spec = env.unwrapped.spec_
    assert spec.reward.variant is RewardVariant.paper
    assert env.unwrapped.task.reward_info_keys == ("r_contact", "r_vial")
    trace = press_and_descend(env)
    np.testing.assert_allclose([t[1] for t in trace], PAPER_REWARDS, atol=1e-4)
    assert max(np.linalg.norm(t[2]["force"]) for t in trace) > 20.0  # hard presses, and no force term
    for obs, reward, info in trace:
        distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) / spec.reward.distance_unit
        paper = -distance + spec.reward.w0 * info["r_contact"] + spec.reward.w1 * info["r_vial"]
        assert reward == pytest.approx(paper, abs=1e-5)


@pytest.mark.parametrize(
    ("force", "expected"),
    [
        ((0.0, 0.0, 0.0), 0.0),  # free space: the contact term speaks, not this one
        ((0.0, -5.0, 2.0), 0.0),  # scraping in the band
        ((0.0, -2.0, 0.0), 0.0),  # the band's edges belong to it
        ((0.0, -10.0, 0.0), 0.0),
        ((0.0, -0.5, 0.0), -0.5 * 0.75),  # touching too lightly: a quarter of the minimum
        ((0.0, -15.0, 0.0), -0.5),  # half-way from the band to the limit
        ((0.0, -19.9, 0.0), -0.99),
        ((0.0, -25.0, 0.0), -6.0),  # over the limit: the full overshoot and the limit's penalty
        ((0.0, 0.0, 25.0), -6.0),  # an |Fz| peak (the floor) counts as much
        ((150.0, -150.0, 0.0), -6.0),  # bounded however hard the peak
    ],
)
def test_the_force_term_rewards_the_band_and_penalises_over_the_limit(force, expected):
    assert float(force_band_term(np.array(force), ForceBandSpec())) == pytest.approx(expected, abs=1e-6)


def test_the_force_term_never_rewards_pressing_harder_past_the_band():
    magnitudes = np.linspace(2.0, 60.0, 200)
    terms = force_band_term(np.stack([np.zeros(200), -magnitudes, np.zeros(200)], axis=-1), ForceBandSpec())
    assert terms.shape == (200,)
    assert np.all(np.diff(terms) <= 0.0) and terms[0] == 0.0 and terms[-1] == pytest.approx(-6.0)


def test_the_force_band_variant_adds_exactly_the_force_term(make_env):
    paper = press_and_descend(make_env())
    band_env = make_env(reward=FORCE_BAND)
    assert band_env.unwrapped.task.reward_info_keys == ("r_contact", "r_vial", "force")
    band = press_and_descend(band_env)
    spec = band_env.unwrapped.spec_.reward.force_band
    for (_, r_paper, info), (_, r_band, band_info) in zip(paper, band, strict=True):
        np.testing.assert_array_equal(info["force"], band_info["force"])  # the same physics
        assert r_band == pytest.approx(r_paper + float(force_band_term(info["force"], spec)), abs=1e-5)
    # The full-speed impact on the wall is over the limit, and penalised; pressing gently is not.
    pairs = zip(paper, band, strict=True)
    assert any(np.linalg.norm(i["force"]) > 20.0 and r_b < r_p - 5.0 for (_, r_p, i), (_, r_b, _) in pairs)
    gentle = press_and_descend(make_env(reward=FORCE_BAND), push=0.02, steps=12)[-1]
    assert 2.0 <= np.hypot(*gentle[2]["force"][:2]) <= 10.0
    assert float(force_band_term(gentle[2]["force"], spec)) == 0.0


def test_the_force_reward_is_her_correct_after_the_simulator_moved_on(make_env):
    env = make_env(reward=FORCE_BAND, randomisation={"force_sensor": {"noise_std": 0.5, "bias": 1.0}})
    trace = press_and_descend(env, steps=14) + press_and_descend(env, seed=1, push=0.3, steps=10)
    achieved = np.stack([t[0]["achieved_goal"] for t in trace])
    desired = np.stack([t[0]["desired_goal"] for t in trace])
    infos = np.array([dict(t[2]) for t in trace])  # what HER stores (copy_info_dict=True)
    rewards = np.array([t[1] for t in trace])
    forces = np.stack([i["force"] for i in infos])
    assert np.linalg.norm(forces, axis=-1).max() > 20.0 and np.any(force_band_term(forces, ForceBandSpec()) == 0.0)
    env.reset(seed=7)  # the simulator is elsewhere now: a reward reading it would differ
    for _ in range(5):
        env.step(np.array([0.0, 0.0, 1.0], dtype=np.float32))
    np.testing.assert_allclose(env.unwrapped.compute_reward(achieved, desired, infos), rewards, atol=1e-5)
    # HER's relabelling (the achieved goal as the goal) leaves the goal-independent terms.
    relabelled = env.unwrapped.compute_reward(achieved, achieved, infos)
    terms = np.array([i["r_contact"] + i["r_vial"] for i in infos]) + force_band_term(forces, ForceBandSpec())
    np.testing.assert_allclose(relabelled, terms, atol=1e-5)


def test_the_force_reward_without_the_force_in_info_says_what_to_do(make_env):
    env = make_env(reward=FORCE_BAND)
    with pytest.raises(ValueError, match="copy_info_dict"):
        env.unwrapped.compute_reward(np.zeros((1, 3)), np.zeros((1, 3)), [{"r_contact": 0.0, "r_vial": 0.0}])


@pytest.mark.parametrize(
    ("reward", "words"),
    [
        ({"variant": "gentle"}, "'paper' or 'force_band'"),
        ({"force_band": {"max_n": 30.0}}, "min_normal_n < max_n < limit_n"),
        ({"force_band": {"w_over": -1.0}}, "greater than or equal to 0"),
        ({"force_band": {"peak": 3}}, "Extra inputs are not permitted"),
    ],
)
def test_bad_force_band_parameters_are_refused(reward, words):
    with pytest.raises(ValidationError, match=words):
        TaskSpec.model_validate({"reward": reward})


def lower_beside_the_vial(env, steps: int = 12):
    """Start 19 mm off the axis beyond the goals' wall, over the rim, and go straight down: the tip
    passes the rim outside the glass (the path Experiment II's seed 1 keeps, docs/results.md (b))."""
    env.reset(seed=0)
    return [env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32)) for _ in range(steps)]


BESIDE = {"start": {"low": (0.0, 0.019, 0.07), "high": (0.0, 0.019, 0.07)}}


def test_the_papers_reward_never_penalises_a_blade_beside_the_vial(make_env):
    trace = lower_beside_the_vial(make_env("scrapelab/PandaInsertScrape-v0", **BESIDE))
    below = [info for *_, info in trace if info["outside_below_rim"]]
    assert below and not any(info["inside"] for *_, info in trace)
    assert all(info["r_contact"] == 0.0 for *_, info in trace)


def test_the_outside_penalty_makes_the_path_beside_the_vial_pay_below_the_rim(make_env):
    env = make_env("scrapelab/PandaInsertScrape-v0", reward={"outside_penalty": True}, **BESIDE)
    trace = lower_beside_the_vial(env)
    rim = env.unwrapped.spec_.vial.height
    for obs, _, _, _, info in trace:
        assert info["r_contact"] == (-1.0 if info["outside_below_rim"] else 0.0)
        tip_z = env.unwrapped.task.to_vial_frame(obs["achieved_goal"])[2]
        assert info["outside_below_rim"] == (tip_z < rim)  # the tip 19 mm off the axis: outside all along
    assert any(info["outside_below_rim"] for *_, info in trace) and not all(
        info["outside_below_rim"] for *_, info in trace
    )
    # As HER-correct as the paper's terms: the penalty is in the step's info.
    achieved = np.stack([t[0]["achieved_goal"] for t in trace])
    desired = np.stack([t[0]["desired_goal"] for t in trace])
    infos = np.array([dict(t[4]) for t in trace])
    env.reset(seed=3)
    np.testing.assert_allclose(env.unwrapped.compute_reward(achieved, desired, infos), [t[1] for t in trace], atol=1e-5)


def test_the_outside_penalty_leaves_a_scrape_inside_the_vial_as_the_paper_rewards_it(make_env):
    paper = press_and_descend(make_env())
    penalised = press_and_descend(make_env(reward={"outside_penalty": True}))
    assert not any(t[2]["outside_below_rim"] for t in paper)
    np.testing.assert_allclose([t[1] for t in penalised], PAPER_REWARDS, atol=1e-4)
