"""The task is solvable without learning, powder comes off where the blade went, runs are repeatable."""

import math

import numpy as np

from tests.conftest import run_scripted


def test_scripted_controller_solves_experiment_one(make_env):
    env = make_env()
    for seed in range(5):
        trace = run_scripted(env, seed)
        obs, _, terminated, info, _ = trace[-1]
        assert terminated and info["is_success"]
        assert (
            np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]) < env.unwrapped.spec_.reward.distance_threshold
        )
        contact = [t[3]["wall_contact"] for t in trace]
        first = contact.index(True)
        assert all(contact[first:]), "contact is held once the blade is on the wall"


def test_scripted_controller_inserts_and_scrapes(make_env):
    env = make_env("scrapelab/PandaInsertScrape-v0")
    successes = 0
    for seed in range(6):
        trace = run_scripted(env, seed)
        infos = [t[3] for t in trace]
        assert not infos[0]["inside"]
        successes += infos[-1]["is_success"]
    assert successes >= 4


def test_a_pass_removes_powder_from_the_swept_cells_only(make_env):
    env = make_env()
    u = env.unwrapped
    env.reset(seed=0)
    before = u.task.powder.cells.copy()
    controller_trace = []
    swept = set()
    prev = u.task.to_vial_frame(u.robot.get_tcp_position())
    from workflows.scripted import ScriptedScraper

    controller = ScriptedScraper(u.spec_)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        action, _ = controller.predict(obs)
        obs, _, terminated, _, info = env.step(action)
        now = u.task.to_vial_frame(u.robot.get_tcp_position())
        if info["wall_force"] >= u.spec_.powder.contact_threshold:
            sectors, bands = u.task.powder.swept_cells(
                math.atan2(now[1], now[0]), u.task._blade_half_angle, prev[2], now[2]
            )
            swept |= set(zip(sectors.tolist(), bands.tolist(), strict=True))
        prev = now
        controller_trace.append(info)
        if terminated:
            break
    after = u.task.powder.cells
    changed = {tuple(ix) for ix in np.argwhere(after < before)}
    assert changed, "the pass removed powder"
    assert changed <= swept
    # The blade runs down the wall region in front of it (sector 0, and its neighbours) over the coat.
    assert {s for s, _ in changed} <= {0, 1, u.spec_.powder.sectors - 1}
    assert len({b for _, b in changed}) >= u.spec_.powder.bands - 2
    # info["powder_removed"] adds up to what left the wall.
    removed = sum(i["powder_removed"] for i in controller_trace)
    assert abs(removed - (1.0 - after.sum() / before.sum())) < 1e-9


def test_rotating_the_vial_brings_another_sector_under_the_blade(make_env):
    env = make_env()
    u = env.unwrapped
    step = 2 * math.pi / u.spec_.powder.sectors
    obs, _ = env.reset(seed=0, options={"vial_rotation": -5 * step})
    from workflows.scripted import ScriptedScraper

    controller = ScriptedScraper(u.spec_)
    for _ in range(50):
        action, _ = controller.predict(obs)
        obs, _, terminated, _, _ = env.step(action)
        if terminated:
            break
    per_sector = u.task.powder.sector_remaining()
    assert per_sector[5] < 0.8
    assert per_sector[0] == 1.0 and per_sector[10] == 1.0


def test_keep_powder_carries_the_map_across_episodes(make_env):
    env = make_env()
    run_scripted(env, seed=0)
    left = env.unwrapped.task.powder.remaining_fraction()
    assert left < 1.0
    env.reset(seed=1, options={"keep_powder": True})
    assert env.unwrapped.task.powder.remaining_fraction() == left
    env.reset(seed=1)
    assert env.unwrapped.task.powder.remaining_fraction() == 1.0


def test_powder_profiles(make_env):
    one_side = make_env(powder={"profile": "one_side"}).unwrapped.task.powder
    assert one_side.initial[0].all() and not one_side.initial[12].any()
    a = make_env(powder={"profile": "patches", "seed": 1}).unwrapped.task.powder.initial
    b = make_env(powder={"profile": "patches", "seed": 1}).unwrapped.task.powder.initial
    c = make_env(powder={"profile": "patches", "seed": 2}).unwrapped.task.powder.initial
    assert 0 < a.mean() < 1 and np.array_equal(a, b) and not np.array_equal(a, c)


def _rollout(env, seed):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs["observation"].copy()]
    for _ in range(25):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        out.append(np.append(obs["observation"], reward))
    return np.concatenate([o.ravel() for o in out]), obs["desired_goal"].copy()


def test_same_seed_same_trajectory(make_env):
    first = make_env()
    second = make_env()
    a, goal_a = _rollout(first, seed=7)
    b, goal_b = _rollout(second, seed=7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(goal_a, goal_b)
    _rollout(first, seed=3)  # unrelated episodes in between change nothing,
    run_scripted(first, seed=4)  # not even one that ends pressed against the wall
    c, _ = _rollout(first, seed=7)
    np.testing.assert_array_equal(a, c)
    _, goal_d = _rollout(first, seed=8)
    assert not np.array_equal(goal_a, goal_d)


def test_save_and_restore_state(make_env):
    env = make_env()
    u = env.unwrapped
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([0.0, 0.3, -0.5], dtype=np.float32))
    state = u.save_state()
    cells = u.task.powder.cells.copy()
    later = [env.step(np.array([0.0, 0.05, -1.0], dtype=np.float32))[0]["observation"] for _ in range(5)]
    u.restore_state(state)
    np.testing.assert_array_equal(u.task.powder.cells, cells)
    again = [env.step(np.array([0.0, 0.05, -1.0], dtype=np.float32))[0]["observation"] for _ in range(5)]
    # pybullet's restore leaves its solver's warm start out: the replay agrees to a few micrometres.
    np.testing.assert_allclose(np.array(later)[:, :3], np.array(again)[:, :3], atol=5e-5)
    np.testing.assert_allclose(np.array(later)[:, 3:], np.array(again)[:, 3:], atol=5e-3)
    u.remove_state(state)
