"""Domain randomisation: off by default, each parameter changes what it says per episode, drawn from
the env's seeded RNG, and validated with messages that name the field."""

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pydantic import ValidationError
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from workflows import ENV_IDS
from workflows.envs.config import DomainRandomisation, TaskSpec
from workflows.envs.world import VIAL_POSITION, wall_reach_y

EVERYTHING = {
    "vial": {
        "inner_radius": (0.010, 0.015),
        "height": (0.050, 0.065),
        "free_probability": 0.5,
        "friction": (0.3, 0.6),
        "mass": (0.010, 0.030),
        "position_error": 0.002,
    },
    "force_sensor": {"noise_std": 0.3, "bias": 1.0},
    "action_delay": (0, 2),
}
UP = np.array([0.0, 0.0, 1.0], dtype=np.float32)
STILL = np.zeros(3, dtype=np.float32)


def vial_dynamics(env):
    """(mass, lateral friction) of the vial's base link, as pybullet has them."""
    u = env.unwrapped
    info = u.sim.physics_client.getDynamicsInfo(u.task.vial_id, -1)
    return info[0], info[1]


def episode(env, seed: int, actions) -> list:
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info)]
    for action in actions:
        obs, reward, _, _, info = env.step(action)
        out.append((obs, reward, info))
    return out


def test_randomisation_is_off_by_default(make_env):
    assert TaskSpec().randomisation == DomainRandomisation()
    env = make_env()
    u = env.unwrapped
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert u.task.vial is u.spec_.vial and not u.task.rebuilds_vial
        assert np.all(u.task.vial_offset == 0.0) and u.robot.action_delay == 0
        assert np.all(u.robot.force_bias == 0.0)
        np.testing.assert_array_equal(info["measured_force"], info["force"])


def test_episodes_see_vials_of_the_radius_range_and_the_goal_follows_the_actual_wall(make_env):
    env = make_env(randomisation={"vial": {"inner_radius": (0.010, 0.015)}})
    u = env.unwrapped
    radii = []
    for seed in range(4):
        trace = episode(env, seed, [np.array([0.0, 1.0, 0.0], dtype=np.float32)] * 5)
        vial = u.task.vial
        radii.append(vial.inner_radius)
        goal = trace[0][0]["desired_goal"] - u.task.vial_floor_centre()
        assert goal[1] == pytest.approx(wall_reach_y(u.spec_, float(goal[0]), vial) - 0.0003, abs=1e-9)
        # The blade, pushed towards the wall, stops where this episode's vial has it: at the goal's y.
        tcp = trace[-1][0]["achieved_goal"] - u.task.vial_floor_centre()
        assert trace[-1][2]["wall_contact"] and tcp[1] == pytest.approx(goal[1], abs=0.001)
    assert all(0.010 <= r <= 0.015 for r in radii) and np.ptp(radii) > 0.001


def test_the_start_moves_with_the_rim_of_a_randomised_height(make_env):
    env = make_env(randomisation={"vial": {"height": (0.050, 0.065)}})
    u = env.unwrapped
    heights = []
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        height = u.task.vial.height
        heights.append(height)
        start_below_rim = u.spec_.vial.height - u.spec_.start.low[2]  # 10 mm on the nominal vial
        tcp_z = obs["observation"][2] - u.task.vial_floor_centre()[2]
        assert tcp_z == pytest.approx(height - start_below_rim, abs=0.001) and info["inside"]
    assert all(0.050 <= h <= 0.065 for h in heights) and np.ptp(heights) > 0.002


def test_free_probability_stands_the_vial_free_or_in_its_rack(make_env):
    always = make_env(randomisation={"vial": {"free_probability": 1.0}})
    never = make_env(vial={"in_rack": False}, randomisation={"vial": {"free_probability": 0.0}})
    for seed in range(3):
        always.reset(seed=seed)
        never.reset(seed=seed)
        assert not always.unwrapped.task.vial.in_rack and vial_dynamics(always)[0] > 0.0  # free: it has mass
        assert never.unwrapped.task.vial.in_rack and vial_dynamics(never)[0] == 0.0  # in a rack: fixed
    half = make_env(randomisation={"vial": {"free_probability": 0.5}})
    seen = set()
    for seed in range(12):
        half.reset(seed=seed)
        seen.add(half.unwrapped.task.vial.in_rack)
    assert seen == {True, False}


def test_friction_and_mass_are_drawn_in_their_ranges(make_env):
    friction_only = make_env(randomisation={"vial": {"friction": (0.3, 0.6)}})  # no rebuild: changeDynamics
    varied = {"vial": {"mass": (0.010, 0.030), "friction": (0.3, 0.6)}}
    rebuilt = make_env(vial={"in_rack": False}, randomisation=varied)
    frictions, masses = [], []
    for seed in range(4):
        friction_only.reset(seed=seed)
        assert not friction_only.unwrapped.task.rebuilds_vial
        assert vial_dynamics(friction_only)[1] == pytest.approx(friction_only.unwrapped.task.vial.friction)
        frictions.append(vial_dynamics(friction_only)[1])
        rebuilt.reset(seed=seed)
        u = rebuilt.unwrapped
        links = range(-1, u.sim.physics_client.getNumJoints(u.task.vial_id))
        total = sum(u.sim.physics_client.getDynamicsInfo(u.task.vial_id, link)[0] for link in links)
        assert total == pytest.approx(u.task.vial.mass)
        assert vial_dynamics(rebuilt)[1] == pytest.approx(u.task.vial.friction)
        masses.append(total)
    assert all(0.3 <= f <= 0.6 for f in frictions) and np.ptp(frictions) > 0.02
    assert all(0.010 <= m <= 0.030 for m in masses) and np.ptp(masses) > 0.002


def test_the_vial_stands_off_its_place_by_the_position_error(make_env):
    env = make_env(randomisation={"vial": {"position_error": 0.003}})
    u = env.unwrapped
    offsets = []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        offset = u.task.vial_centre()[:2] - VIAL_POSITION[:2]
        np.testing.assert_allclose(offset, u.task.vial_offset[:2], atol=1e-9)
        assert np.all(np.abs(offset) <= 0.003)
        offsets.append(offset)
        # The goal stays where the vial is believed to be (the nominal place), as on a real bench.
        goal = obs["desired_goal"] - u.task.vial_floor_centre()
        assert goal[1] == pytest.approx(wall_reach_y(u.spec_, float(goal[0])) - 0.0003, abs=1e-9)
    assert np.ptp(np.array(offsets), axis=0).min() > 0.001


def test_sensor_noise_has_the_configured_std_and_the_bias_is_per_episode(make_env):
    noisy = make_env(randomisation={"force_sensor": {"noise_std": 0.5}})
    trace = episode(noisy, 0, [STILL] * 60)  # free space: the true force is zero
    readings = np.stack([t[2]["measured_force"] for t in trace[1:]])
    assert np.all(np.stack([t[2]["force"] for t in trace]) == 0.0)
    assert readings.std() == pytest.approx(0.5, rel=0.15) and abs(readings.mean()) < 0.15
    obs = trace[-1][0]["observation"]
    np.testing.assert_allclose(obs[3:], np.tanh(trace[-1][2]["measured_force"] / 10.0), atol=1e-6)

    biased = make_env(randomisation={"force_sensor": {"bias": 2.0}})
    biases = []
    for seed in range(3):
        trace = episode(biased, seed, [STILL] * 5)
        errors = np.stack([t[2]["measured_force"] - t[2]["force"] for t in trace[1:]])
        np.testing.assert_allclose(errors, np.broadcast_to(errors[0], errors.shape))  # constant in an episode
        assert np.all(np.abs(errors[0]) <= 2.0)
        biases.append(errors[0])
    assert np.ptp(np.array(biases), axis=0).min() > 0.1


def test_action_delay_holds_the_arm_for_the_latency(make_env):
    def rise(env) -> list[float]:
        trace = episode(env, 0, [UP] + [STILL] * 4)
        z = [t[0]["achieved_goal"][2] for t in trace]
        return [b - a for a, b in itertools.pairwise(z)]

    prompt = rise(make_env())
    late = rise(make_env(randomisation={"action_delay": (2, 2)}))
    assert prompt[0] > 0.001 and late[0] < 0.0002 and late[1] < 0.0002
    assert late[2] == pytest.approx(prompt[0], abs=0.0003)  # the same step, two steps later


def test_blade_stiffness_is_drawn_per_episode(make_env):
    """How much the blade flexes differs from scraper to scraper: the same push on the wall gives a
    different force from episode to episode, inside what the range's two ends give."""

    def wall_force(env, seed: int) -> float:
        trace = episode(env, seed, [np.array([0.0, 1.0, 0.0], dtype=np.float32)] * 6)
        return abs(float(trace[-1][-1]["force"][1]))

    soft = wall_force(make_env(scraper={"blade_stiffness": 300.0}), 0)
    stiff = wall_force(make_env(scraper={"blade_stiffness": 3000.0}), 0)
    env = make_env(randomisation={"blade_stiffness": (300.0, 3000.0)})
    drawn = [wall_force(env, seed) for seed in range(4)]
    assert soft < stiff
    assert np.ptp(drawn) > 0.2 * (stiff - soft)
    assert all(0.5 * soft < f < 1.5 * stiff for f in drawn)


def test_randomisation_is_reproducible_with_a_seed(make_env):
    actions = [np.array([0.0, 1.0, -0.2], dtype=np.float32)] * 3 + [np.array([0.0, 0.1, -0.5], dtype=np.float32)] * 5
    env = make_env(randomisation=EVERYTHING, reward={"variant": "force_band"})
    first = episode(env, 3, actions)
    episode(env, 5, actions)  # another episode between: nothing carries over
    again = episode(env, 3, actions)
    fresh = episode(make_env(randomisation=EVERYTHING, reward={"variant": "force_band"}), 3, actions)
    for other in (again, fresh):
        for (obs_a, r_a, info_a), (obs_b, r_b, info_b) in zip(first, other, strict=True):
            for key in obs_a:
                np.testing.assert_allclose(obs_a[key], obs_b[key], atol=1e-9)
            assert r_a == pytest.approx(r_b, abs=1e-6)
            np.testing.assert_allclose(info_a["measured_force"], info_b["measured_force"], atol=1e-9)
    vials = set()
    for seed in range(3):
        env.reset(seed=seed)
        vials.add(env.unwrapped.task.vial)
    assert len(vials) == 3


def test_the_next_pass_over_a_vial_keeps_that_vial(make_env):
    env = make_env(randomisation={"vial": EVERYTHING["vial"]})
    u = env.unwrapped
    env.reset(seed=0)
    vial, offset = u.task.vial, u.task.vial_offset.copy()
    for seed in (1, 2):
        env.reset(seed=seed, options={"keep_powder": True})
        assert u.task.vial == vial and np.array_equal(u.task.vial_offset, offset)
        assert vial_dynamics(env)[1] == pytest.approx(vial.friction)
    env.reset(seed=1)
    assert u.task.vial != vial


def test_turning_on_the_sensor_leaves_the_drawn_vials_starts_and_goals_alone(make_env):
    vial_only = make_env(randomisation={"vial": EVERYTHING["vial"]})
    with_sensor = make_env(randomisation=EVERYTHING)
    for seed in range(3):
        a, _ = vial_only.reset(seed=seed)
        b, _ = with_sensor.reset(seed=seed)
        np.testing.assert_array_equal(a["desired_goal"], b["desired_goal"])
        assert vial_only.unwrapped.task.vial == with_sensor.unwrapped.task.vial


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_the_env_checkers_pass_with_everything_randomised(make_env, env_id):
    gym_check_env(make_env(env_id, randomisation=EVERYTHING).unwrapped, skip_render_check=True)
    sb3_check_env(make_env(env_id, randomisation=EVERYTHING, reward={"variant": "force_band"}).unwrapped, warn=True)


@pytest.mark.parametrize(
    ("randomisation", "words"),
    [
        ({"vial": {"inner_radius": (0.015, 0.010)}}, "inner_radius: low (0.015) is above high (0.01)"),
        ({"vial": {"height": (0.065, 0.05)}}, "height: low (0.065) is above high (0.05)"),
        ({"vial": {"inner_radius": (0.004, 0.010)}}, "greater than or equal to 0.006"),
        ({"vial": {"height": (0.030, 0.060)}}, "at radius 0.0125 m, height 0.03 m: powder.z_max (0.046 m) is above"),
        ({"vial": {"free_probability": 1.5}}, "less than or equal to 1"),
        ({"vial": {"friction": (0.6, 0.3)}}, "friction: low (0.6) is above high (0.3)"),
        ({"vial": {"mass": (0.0, 0.02)}}, "greater than 0"),
        ({"vial": {"position_error": 0.004}}, "below the goal tolerance"),
        ({"force_sensor": {"noise_std": -0.1}}, "greater than or equal to 0"),
        ({"force_sensor": {"bias": -1}}, "greater than or equal to 0"),
        ({"action_delay": (3, 1)}, "action_delay: low (3) is above high (1)"),
        ({"action_delay": (0, 50)}, "less than or equal to 10"),
        ({"blade_stiffness": (2000.0, 500.0)}, "blade_stiffness: low (2000.0) is above high (500.0)"),
        ({"blade_stiffness": (10.0, 500.0)}, "greater than or equal to 50"),
        ({"vial": {"colour": (0, 1)}}, "Extra inputs are not permitted"),
    ],
)
def test_nonsense_randomisation_is_refused_with_a_clear_message(randomisation, words):
    with pytest.raises(ValidationError) as err:
        gym.make("scrapelab/PandaScrape-v0", randomisation=randomisation)
    assert words in str(err.value)


def test_every_vial_of_the_ranges_must_fit_the_scraper():
    with pytest.raises(ValidationError, match=r"radius 0\.0065 m, height 0\.06 m: a 12\.0 mm wide blade does not fit"):
        TaskSpec.model_validate(
            {"scraper": {"blade_width": 0.012}, "randomisation": {"vial": {"inner_radius": (0.0065, 0.012)}}}
        )
    with pytest.raises(ValidationError, match=r"height 0\.13 m: scraper\.blade_length"):
        TaskSpec.model_validate({"randomisation": {"vial": {"height": (0.05, 0.13)}}})
