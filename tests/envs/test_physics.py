"""Force, contact, vial motion and reward behave as the paper's task requires."""

import math

import numpy as np
import pytest

from tests.conftest import run_scripted


def press_on_wall(env, push: float = 0.05, steps: int = 12):
    env.reset(seed=0)
    info = {}
    for i in range(steps):
        _, _, _, _, info = env.step(np.array([0.0, 1.0 if i < 3 else push, 0.0], dtype=np.float32))
    return info


def test_free_space_force_is_zero(make_env):
    env = make_env()
    env.reset(seed=0)
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.0, 0.0, -0.5], dtype=np.float32))
    assert np.allclose(info["force"], 0.0, atol=1e-6)
    assert np.allclose(obs["observation"][3:], 0.0, atol=1e-6)
    assert not info["wall_contact"] and info["r_contact"] == -1.0


def test_pressing_the_wall_gives_a_force_away_from_it(make_env):
    env = make_env()
    info = press_on_wall(env)
    force = info["force"]
    # The wall is on the +y side of the vial: it pushes the blade back towards -y.
    assert force[1] < -2.0
    assert abs(force[1]) > abs(force[2])
    assert info["wall_contact"] and info["r_contact"] == 0.0


def test_pressing_harder_gives_a_larger_force(make_env):
    env = make_env()
    light = abs(press_on_wall(env, push=0.02)["force"][1])
    firm = abs(press_on_wall(env, push=0.08)["force"][1])
    assert firm > 1.5 * light > 0


def test_friction_opposes_the_scraping_motion(make_env):
    env = make_env()
    press_on_wall(env, push=0.05)
    for _ in range(4):
        _, _, _, _, down = env.step(np.array([0.0, 0.05, -1.0], dtype=np.float32))
    for _ in range(4):
        _, _, _, _, up = env.step(np.array([0.0, 0.05, 1.0], dtype=np.float32))
    assert down["force"][2] > 0.5  # moving down, the wall drags the blade up
    assert up["force"][2] < -0.5


def test_observed_force_is_bounded_even_when_ramming_the_floor(make_env):
    env = make_env()
    env.reset(seed=0)
    for _ in range(30):
        obs, _, _, _, info = env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32))
    assert np.abs(info["force"]).max() > 10.0
    assert env.observation_space["observation"].contains(obs["observation"])


def test_moving_the_free_vial_2cm_triggers_the_vial_penalty(make_env):
    env = make_env(vial={"in_rack": False})
    env.reset(seed=0)
    u = env.unwrapped
    _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert info["r_vial"] == 0.0
    client, vial = u.sim.physics_client, u.task.vial_id
    pos, orn = client.getBasePositionAndOrientation(vial)
    client.resetBasePositionAndOrientation(vial, [pos[0] + 0.025, pos[1], pos[2]], orn)
    obs, reward, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert info["vial_displacement"] > 0.02
    assert info["r_vial"] == pytest.approx(-0.1)
    weights = u.spec_.reward
    distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) / weights.distance_unit
    expected = -distance + weights.w0 * info["r_contact"]
    assert reward == pytest.approx(expected + weights.w1 * -0.1, abs=1e-4)


def test_vial_in_rack_does_not_move_but_a_free_one_can_be_pushed_over(make_env):
    for in_rack in (True, False):
        env = make_env(vial={"in_rack": in_rack}, start={"low": (0.0, -0.03, 0.03), "high": (0.0, -0.03, 0.03)})
        env.reset(seed=0)
        for _ in range(40):  # drive the blade through the vial from the outside
            _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
        if in_rack:
            assert info["vial_displacement"] < 1e-6 and info["vial_tilt"] < 1e-6
        else:
            assert info["vial_displacement"] > 0.01 or info["vial_tilt"] > math.radians(20)


def strongest_push_on_a_free_vial(make_env, mass: float, push: float) -> tuple[float, float]:
    """The most wall force a blade pressing into a free vial of ``mass`` kg (while sliding down, as a
    pass does) ever reaches, and how far the vial was pushed."""
    env = make_env(vial={"in_rack": False, "mass": mass})
    env.reset(seed=0)
    strongest, info = 0.0, {}
    for i in range(20):
        action = [0.0, 1.0, 0.0] if i < 3 else [0.0, push, -0.3]
        _, _, _, _, info = env.step(np.array(action, dtype=np.float32))
        strongest = max(strongest, info["wall_force"])
    return strongest, info["vial_displacement"]


def test_a_free_vial_slides_before_the_blade_presses_it_hard_enough_to_scrape(make_env):
    # Why docs/results.md says no controller can scrape the free 15 g vial: the bench's friction, not
    # the blade, bounds the force; pushing harder only pushes the vial further.
    threshold = make_env().unwrapped.spec_.powder.contact_threshold
    light = [strongest_push_on_a_free_vial(make_env, 0.015, push) for push in (0.02, 0.2)]
    for force, moved in light:
        assert 0.0 < force < threshold / 5 and moved > 1e-3
    assert light[1][1] > 2 * light[0][1]  # a harder push moves the vial further, not the force up
    heavy, _ = strongest_push_on_a_free_vial(make_env, 0.3, 0.2)
    assert heavy > threshold and heavy == pytest.approx(20 * light[1][0], rel=0.15)  # it scales with the weight


def test_compute_reward_on_a_batch_equals_the_step_rewards(make_env):
    env = make_env()
    trace = run_scripted(env, seed=1)
    rng = np.random.default_rng(0)
    env.reset(seed=2)
    for _ in range(20):  # and some wandering without contact
        obs, reward, terminated, _, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        trace.append((obs, reward, terminated, info, None))
    achieved = np.stack([t[0]["achieved_goal"] for t in trace])
    desired = np.stack([t[0]["desired_goal"] for t in trace])
    infos = np.array([t[3] for t in trace])
    rewards = np.array([t[1] for t in trace])
    batch = env.unwrapped.compute_reward(achieved, desired, infos)
    assert batch.shape == rewards.shape
    np.testing.assert_allclose(batch, rewards, atol=1e-5)
    # Relabelled goals (as HER does) change the goal term only.
    relabelled = env.unwrapped.compute_reward(achieved, achieved, infos)
    contact_terms = np.array([i["r_contact"] for i in infos]) * env.unwrapped.spec_.reward.w0
    np.testing.assert_allclose(relabelled, contact_terms, atol=1e-5)


def test_compute_reward_without_info_says_what_to_do(make_env):
    env = make_env()
    with pytest.raises(ValueError, match="copy_info_dict"):
        env.unwrapped.compute_reward(np.zeros((2, 3)), np.zeros((2, 3)), [{}, {}])


def _wall_forces(env, push: float, steps: int) -> list[float]:
    """|F_y| after each of ``steps`` steps pushing into the wall by ``push``, from first contact on."""
    env.reset(seed=0)
    info: dict = {}
    for _ in range(60):  # onto the wall, slowly
        _, _, _, _, info = env.step(np.array([0.0, 0.2, 0.0], dtype=np.float32))
        if abs(info["force"][1]) > 0.3:
            break
    assert abs(info["force"][1]) > 0.3, "the blade never reached the wall"
    forces = []
    for _ in range(steps):
        _, _, _, _, info = env.step(np.array([0.0, push, 0.0], dtype=np.float32))
        forces.append(abs(float(info["force"][1])))
    return forces


def test_a_flexible_blade_builds_force_gradually_where_a_rigid_one_jumps(make_env):
    """A rigid blade on glass: one small step into the wall is tens of newtons, and stays so. A
    flexible blade (``scraper.blade_stiffness``): the same steps add a few newtons each, so the force
    is what the arm's pushing has accumulated, and a light touch is a light force."""
    rigid = _wall_forces(make_env(), push=0.1, steps=6)
    flexible = _wall_forces(make_env(scraper={"blade_stiffness": 700.0}), push=0.1, steps=6)
    assert min(rigid[1:]) > 10.0  # ~64 N/mm: a 0.25 mm step is ~20 N
    assert flexible[0] < 5.0 < flexible[-1]  # it grows with the pushing
    assert flexible[-1] > flexible[0] + 3.0
    assert max(flexible) < max(rigid)


def test_a_flexible_blade_holding_still_keeps_its_force(make_env):
    env = make_env(scraper={"blade_stiffness": 700.0})
    pushed = _wall_forces(env, push=0.3, steps=4)[-1]
    held = []
    for _ in range(5):
        _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
        held.append(abs(float(info["force"][1])))
    assert pushed > 2.0 and min(held) > 0.3 * pushed  # the bent blade still presses while the arm holds
