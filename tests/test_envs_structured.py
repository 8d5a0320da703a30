"""Dict / Tuple observations: flattened in Gymnasium's order, their layout (Hello's obs_layout)
written and read back; the optional extras' ids (dm_control through Shimmy, Gymnasium-Robotics'
mazes) made through valex's own path, and a clear error when an extra is missing."""

import copy
import importlib
import importlib.util

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from valex import protocol as p
from valex.collector import final_success
from valex.envs import env_spec_summary, make_env, make_vector_env, obs_layout, obs_slices
from valex.protocol import layout

_SPACE = gym.spaces.Dict(
    {
        "pos": gym.spaces.Box(-1, 1, (2,), np.float32),
        "grid": gym.spaces.Box(0, 1, (2, 3), np.float32),
        "mode": gym.spaces.Discrete(3),
        "pair": gym.spaces.Tuple((gym.spaces.Box(-1, 1, (), np.float32), gym.spaces.Box(-1, 1, (1,), np.float32))),
        "a b": gym.spaces.Box(-1, 1, (1,), np.float32),
    }
)


class _DictEnv(gym.Env):
    """A Dict observation of every leaf kind; episodes end after 2 steps with ``info["success"]``
    as Gymnasium-Robotics' mazes report it."""

    def __init__(self):
        self.observation_space = copy.deepcopy(_SPACE)  # sampled from: each env its own generator
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.observation_space.seed(seed)
        self.n = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.n += 1
        return self.observation_space.sample(), 0.0, self.n == 2, False, {"success": self.n == 2}


gym.register("ValexDictToy-v0", entry_point=_DictEnv)

_LAYOUT = "a%20b:1,grid:2x3,mode:3,pair.0:,pair.1:1,pos:2"  # Gymnasium sorts a Dict's keys


def test_dict_observations_flatten_in_gymnasiums_order_and_the_layout_finds_each_leaf():
    assert obs_layout(_SPACE) == _LAYOUT and obs_layout(gym.spaces.Box(-1, 1, (3,))) == ""
    envs, obs = make_vector_env("ValexDictToy-v0", 2, 0)
    spec = env_spec_summary(envs)
    assert (spec.obs_dim, spec.obs_layout, obs.shape) == (14, _LAYOUT, (2, 14))
    assert layout.size(spec.obs_layout) == spec.obs_dim
    env = make_env("ValexDictToy-v0")
    raw = _SPACE.sample()
    flat = gym.spaces.flatten(_SPACE, raw)
    np.testing.assert_array_equal(env.observation(raw), flat)  # FlattenObservation is spaces.flatten
    leaves = obs_slices(spec.obs_layout)
    assert list(leaves) == ["a%20b", "grid", "mode", "pair.0", "pair.1", "pos"]
    for path, value in [("a%20b", raw["a b"]), ("grid", raw["grid"]), ("pos", raw["pos"]), ("pair.1", raw["pair"][1])]:
        s, shape = leaves[path]
        np.testing.assert_array_equal(flat[s].reshape(shape), value)
    s, shape = leaves["mode"]
    assert shape == (3,) and flat[s].argmax() == raw["mode"]  # a Discrete is one-hot
    assert leaves["pair.0"][1] == () and flat[leaves["pair.0"][0]] == raw["pair"][0]


def test_the_mazes_success_key_reaches_the_episode_stats():
    envs, _ = make_vector_env("ValexDictToy-v0", 2, 0)
    for _ in range(2):
        *_, info = envs.step(np.zeros((2, 2), np.float32))
    assert [final_success(info, k) for k in range(2)] == [True, True]


def test_a_hello_carries_the_layout_and_refuses_one_that_does_not_fill_obs_dim():
    a = np.ones(2, np.float32)
    hello = p.Hello("a", "ValexDictToy-v0", 2, 14, _LAYOUT, 2, -a, a, 0, "h", 1, "t")
    assert p.decode(p.encode(hello), p.Hello).obs_layout == _LAYOUT
    for bad, match in [(_LAYOUT + ",x:1", "fill 15 values, obs_dim is 14"), ("pos:2y", "not dims joined by 'x'")]:
        hello.obs_layout = bad
        with pytest.raises(p.Invalid, match=f"obs_layout: .*{match}"):
            p.decode(p.encode(hello), p.Hello)
    for bad in ["x", "a:2,", ":2", "a b:2", "a..b:2", "a:2x", "a:-1", "a:+1", "a:2,b"]:  # as layout.rs refuses
        with pytest.raises(ValueError):
            layout.parse(bad)


@pytest.mark.parametrize(
    "env_id, extra", [("dm_control/cartpole-swingup_sparse-v0", "dmc"), ("PointMaze_Medium-v3", "robotics")]
)
def test_a_missing_extra_is_named(monkeypatch, env_id, extra):
    real = importlib.import_module

    def without_extras(name, *args):
        if name.split(".")[0] in ("dm_control", "shimmy", "gymnasium_robotics"):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real(name, *args)

    monkeypatch.setattr(importlib, "import_module", without_extras)
    with pytest.raises(ValueError, match=rf"{env_id} needs the optional extra valex\[{extra}\].*pip install"):
        make_env(env_id)


def _needs(module):
    return pytest.mark.skipif(importlib.util.find_spec(module) is None, reason=f"{module} not installed")


def _steps(env_id, k=2, n=5):
    check_env(make_env(env_id), skip_render_check=True)  # the flattened env keeps Gymnasium's API
    envs, obs = make_vector_env(env_id, k, 0)
    spec = env_spec_summary(envs)
    assert obs.shape == (k, spec.obs_dim) and np.isfinite(obs).all()
    for _ in range(n):
        obs, rew, term, trunc, _ = envs.step(np.tile(spec.act_high, (k, 1)))
        assert obs.shape == (k, spec.obs_dim) and rew.shape == (k,) and np.isfinite(obs).all()
    return envs, spec


@_needs("shimmy")
@pytest.mark.parametrize(
    "env_id, dims, layout_",
    [
        ("dm_control/cartpole-swingup_sparse-v0", (5, 1), "position:3,velocity:2"),
        ("dm_control/reacher-hard-v0", (6, 2), "position:2,to_target:2,velocity:2"),
    ],
)
def test_dm_control_tasks_step_through_valex(env_id, dims, layout_):
    envs, spec = _steps(env_id)
    assert ((spec.obs_dim, spec.act_dim), spec.obs_layout) == (dims, layout_)
    # dm_control's own time limit (20 s of 0.01 s steps) ends the episode: truncated, not terminated.
    single, _ = make_vector_env(env_id, 1, 0)
    for t in range(1, 1001):
        _, _, term, trunc, info = single.step(spec.act_low[None])
        assert not term[0] and trunc[0] == (t == 1000)
    assert info["_final_obs"][0]


@_needs("gymnasium_robotics")
def test_point_maze_steps_through_valex_and_reports_success():
    envs, spec = _steps("PointMaze_Medium-v3")
    assert ((spec.obs_dim, spec.act_dim), spec.obs_layout) == ((8, 2), "achieved_goal:2,desired_goal:2,observation:4")
    assert gym.spec("PointMaze_Medium-v3").max_episode_steps == 600
    env = envs.envs[0]
    leaves = obs_slices(spec.obs_layout)
    obs, _ = env.reset(seed=1)
    goal = obs[leaves["desired_goal"][0]]
    # Put the ball on the goal: the maze reports success (info["success"], valex's success key).
    env.unwrapped.point_env.set_state(goal, np.zeros(2))
    *_, info = env.step(np.zeros(2, np.float32))
    assert info["success"] and np.allclose(env.unwrapped.point_env.data.qpos, goal, atol=0.05)


def test_the_env_server_serves_a_dict_observation_flattened():
    from valex.envserver import spaces
    from valex.envserver.server import EnvServer

    server = EnvServer("ValexDictToy-v0", "dict", num_envs=1)
    ok, raw = server.handle("spec", p.encode(p.EnvOpen("test", 0)))
    spec = p.decode_any(raw)
    assert ok and spaces.from_wire(spec.observation_space) == gym.spaces.flatten_space(_SPACE)
    assert spec.obs_layout == _LAYOUT  # a client finds each leaf as an actor's Hello tells the learner
    ok, raw = server.handle("reset", p.encode(p.EnvReset(spec.session, 4, np.zeros(0, np.uint8), "")))
    local = make_env("ValexDictToy-v0")
    assert ok and np.array_equal(p.decode_any(raw).obs[0], local.reset(seed=4)[0])
