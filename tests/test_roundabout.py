"""The roundabout scenarios (docs/design.md §6): registration, Gymnasium conformance, seeding,
the observation layout, each episode outcome on a scripted trajectory, the pitfalls the env
guards against, the autopilot expert, and the actor's vector-env path."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import valex
from valex.envs import env_spec_summary, make_env, make_vector_env

IDS = list(valex.ROUNDABOUT_IDS)
ONE, TWO = IDS


def _autopilot(**kw):
    from valex.scenarios.autopilot import Autopilot

    return Autopilot(**kw)


def _place_ego(env, lane_index, s, speed=8.0):
    """Teleport the ego onto a lane of the network, along it, at ``s`` metres."""
    e = env.unwrapped
    lane = e.network.get_lane(lane_index)
    e.ego.position = lane.position(s, 0.0)
    e.ego.heading = float(lane.heading_at(s))
    e.ego.speed = speed


def _run(env, act, limit=200):
    for _ in range(limit):
        obs, r, term, trunc, info = env.step(act(env))
        if term or trunc:
            return r, term, trunc, info
    raise AssertionError("episode did not end")


def _hold(action):
    return lambda env: np.asarray(action, np.float32)


@pytest.mark.parametrize("env_id, cars", [(ONE, 1), (TWO, 2)])
def test_registered_by_import_valex_and_made_by_the_actor_path(env_id, cars):
    env = gym.make(env_id)
    assert env.observation_space == gym.spaces.Box(-5, 5, (6 + 6 * cars + 8,), np.float32)
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    spec = env_spec_summary(make_vector_env(env_id, 1, 0)[0])
    assert (spec.obs_dim, spec.act_dim) == (6 + 6 * cars + 8, 2)
    assert make_env(env_id).unwrapped.n_cars == cars


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id):
    check_env(gym.make(env_id).unwrapped)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode_other_seed_other_episode(env_id):
    def episode(seed):
        env, ap = gym.make(env_id), _autopilot()
        obs, _ = env.reset(seed=seed)
        out = [obs]
        while True:
            obs, r, term, trunc, _ = env.step(ap(env))
            out += [obs, np.float32(r)]
            if term or trunc:
                return out

    a, b = episode(3), episode(3)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], episode(4)[0])


def test_observation_layout():
    env = gym.make(TWO)
    obs, info = env.reset(seed=1)
    assert info == {"is_success": False, "outcome": None}
    e = env.unwrapped
    ego, h = e.ego, e.ego.heading
    v = ego.speed * np.array([math.cos(h), math.sin(h)])
    np.testing.assert_allclose(obs[:6], [*ego.position / 100, *v / 20, math.cos(h), math.sin(h)], rtol=1e-6, atol=1e-7)
    for i, car in enumerate(e.cars):
        vc = car.speed * np.array([math.cos(car.heading), math.sin(car.heading)])
        want = [
            *(car.position - ego.position) / 100,
            *(vc - v) / 20,
            math.cos(car.heading - h),
            math.sin(car.heading - h),
        ]
        np.testing.assert_allclose(obs[6 + 6 * i : 12 + 6 * i], want, rtol=1e-5, atol=1e-6)
    assert obs.dtype == np.float32 and obs.shape == (26,)


def test_route_block_follows_the_autopilot_along_its_route():
    # The autopilot keeps to the route: small lateral offset and heading error, waypoints ahead
    # of the car (forward > 0) at about their distance, progress rising to the north exit.
    env = gym.make(ONE)
    obs, _ = env.reset(seed=2)
    assert obs.shape == (20,)
    pilot, rows, done = _autopilot(), [obs[12:]], False
    while not done:
        obs, _, term, trunc, info = env.step(pilot(env.unwrapped))
        rows.append(obs[12:])
        done = term or trunc
    route = np.array(rows)
    assert info["outcome"] == "success"
    assert np.abs(route[:, 0]).max() * 5 < 2.5  # metres off the centre line (the merge is a lane change)
    assert np.abs(route[:, 1]).max() < 0.5 and route[:, 2].min() > 0.85  # sin, cos of the heading error
    assert (route[:, 3] > 0.1).all() and (route[:, 5] > 0.4).all()  # 5 m and 15 m waypoints ahead
    assert np.all(np.diff(route[:, 7]) >= 0) and route[-1, 7] > route[0, 7] + 0.3


def test_success_ten_metres_along_the_north_exit():
    env = gym.make(ONE)
    env.reset(seed=0)
    _place_ego(env, ("nx", "nxs", 0), 5.0, speed=6.0)  # 1.2 m a step: five steps to go
    rewards, infos = [], []
    for _ in range(10):
        _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
        rewards.append(r), infos.append(info)
        if term:
            break
    assert term and not trunc and infos[-1] == {"is_success": True, "outcome": "success"} and rewards[-1] == 1.0
    assert all(i == {"is_success": False, "outcome": None} for i in infos[:-1]) and rewards[:-1] == [0.0] * (
        len(rewards) - 1
    )
    assert 4 <= len(rewards) <= 6


def test_crash_into_a_car():
    env = gym.make(ONE)
    env.reset(seed=0)
    e = env.unwrapped
    car = e.cars[0]
    car.position = e.ego.position + 4.0 * np.array([math.cos(e.ego.heading), math.sin(e.ego.heading)])
    car.heading, car.speed = e.ego.heading, 0.0
    r, term, trunc, info = _run(env, _hold([1.0, 0.0]), limit=5)
    assert (r, term, trunc, info) == (-1.0, True, False, {"is_success": False, "outcome": "crash"})


def test_off_road_to_the_right_of_the_entry():
    env = gym.make(ONE)
    env.reset(seed=0)
    r, term, _, info = _run(env, _hold([0.0, 1.0]), limit=30)
    assert (r, term, info["outcome"]) == (-1.0, True, "offroad")


def test_wrong_way_into_the_south_exit_beside_the_entry():
    env = gym.make(ONE)
    env.reset(seed=0)
    r, term, _, info = _run(env, _hold([0.0, -0.6]), limit=30)
    assert (r, term, info["outcome"]) == (-1.0, True, "wrong_way")
    assert env.unwrapped.ego.lane_index[:2] == ("sxs", "sxr")


def test_wrong_way_on_the_ring():
    env = gym.make(ONE)
    env.reset(seed=0)
    _place_ego(env, ("ee", "nx", 0), 8.0)
    env.unwrapped.ego.heading += math.pi
    r, term, _, info = _run(env, _hold([0.0, 0.0]), limit=2)
    assert (r, term, info["outcome"]) == (-1.0, True, "wrong_way")


def test_another_exit_ends_the_episode_without_reward():
    env = gym.make(ONE)
    env.reset(seed=0)
    _place_ego(env, ("ex", "exs", 0), 9.0)
    r, term, trunc, info = _run(env, _hold([0.0, 0.0]), limit=3)
    assert (r, term, trunc, info["outcome"]) == (0.0, True, False, "wrong_exit")


def test_legal_driving_beside_the_ring_is_on_road():
    # highway-env's on_road tests only the closest lane; the ego must pass anywhere on any lane.
    env = gym.make(ONE)
    env.reset(seed=0)
    e = env.unwrapped
    for idx in [("ses", "se", 0), ("se", "ex", 1), ("se", "ex", 0), ("nx", "nxs", 0)]:
        lane = e.network.get_lane(idx)
        for s in np.linspace(0, lane.length, 7):
            for lat in (-1.5, 0.0, 1.5):
                e.ego.position, e.ego.heading = lane.position(s, lat), float(lane.heading_at(s))
                on, aligned, _ = e._update_ego_lane()
                assert on.any() and aligned.any(), (idx, s, lat)


def test_timeout_after_25_seconds_when_standing_still():
    env = gym.make(ONE)
    env.reset(seed=0)
    n, (r, term, trunc, info) = 0, (None, False, False, {})
    while not (term or trunc):
        _, r, term, trunc, info = env.step(np.array([-1.0, 0.0], np.float32))
        n += 1
    assert (n, r, term, trunc, info) == (125, 0.0, False, True, {"is_success": False, "outcome": "timeout"})
    assert env.unwrapped.ego.speed == 0.0  # full braking never reverses


def test_speeds_are_clamped_and_cars_keep_their_lane():
    env = gym.make(TWO)
    env.reset(seed=2)
    e = env.unwrapped
    e.ego.speed = 19.5
    env.step(np.array([1.0, 0.0], np.float32))
    assert e.ego.speed == 20.0
    for car in e.cars:
        car.speed = 0.1
        car.target_speed = 0.0
    for _ in range(5):
        _, _, term, trunc, _ = env.step(np.array([-1.0, 0.0], np.float32))
        assert all(car.speed >= 0.0 for car in e.cars)
    ap = _autopilot()
    while not (term or trunc):
        _, _, term, trunc, _ = env.step(ap(env))
        assert all(
            car.lane_index[2] == (1 if len(e.network.graph[car.lane_index[0]][car.lane_index[1]]) == 2 else 0)
            for car in e.cars
        )


def test_actions_are_saturated():
    a, b = gym.make(ONE), gym.make(ONE)
    a.reset(seed=5), b.reset(seed=5)
    big = np.array([7.0, -9.0], np.float32)
    np.testing.assert_array_equal(a.step(big)[0], b.step(np.array([1.0, -1.0], np.float32))[0])
    with pytest.raises(ValueError, match="not finite"):
        a.step(np.array([np.nan, 0.0], np.float32))


@pytest.mark.parametrize("env_id", IDS)
def test_autopilot_succeeds_and_emits_actions_in_the_box(env_id):
    env, ap = gym.make(env_id), _autopilot()
    for seed in range(20):
        env.reset(seed=1000 + seed)
        while True:
            a = ap(env)
            assert a.dtype == np.float32 and a.shape == (2,) and np.all(np.abs(a) <= 1.0)
            _, r, term, trunc, info = env.step(a)
            if term or trunc:
                break
        assert info["outcome"] == "success", (seed, info)


@pytest.mark.parametrize("env_id", IDS)
def test_random_actions_and_no_yield_fail(env_id):
    env = gym.make(env_id)
    env.action_space.seed(0)
    random = []
    for seed in range(20):
        env.reset(seed=seed)
        random.append(_run(env, lambda e: e.action_space.sample())[3]["outcome"])
    assert "success" not in random and set(random) <= {"offroad", "wrong_way", "crash", "wrong_exit", "timeout"}
    no_yield = _autopilot(yield_=False)
    outcomes = []
    for seed in range(40):
        env.reset(seed=2000 + seed)
        outcomes.append(_run(env, no_yield)[3]["outcome"])
    assert outcomes.count("crash") >= 5, outcomes  # ≈ 30–40 %: the merge needs interaction


def test_runs_through_the_actor_vector_env():
    envs, obs = make_vector_env(TWO, 2, 7)
    assert obs.shape == (2, 26)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(60):
        obs, rew, term, trunc, infos = envs.step(rng.uniform(-1, 1, (2, 2)).astype(np.float32))
        if "final_obs" in infos:
            ended += int(infos["_final_obs"].sum())
            assert infos["final_info"]["_is_success"][infos["_final_obs"]].all()
            assert set(rew[term]) <= {-1.0, 0.0, 1.0}
    assert ended >= 2 and obs.shape == (2, 26)
