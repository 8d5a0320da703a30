"""Two batches of the same envs driven alike and compared reply by reply: the env server's
in-process ``EnvBatch`` against its worker-process and threaded batches."""

import numpy as np


def same(a, b, got_a, got_b):
    assert got_a[0] == got_b[0], "infos"
    assert np.array_equal(got_a[1], got_b[1]), "final observations"
    for x, y in ((a.obs, b.obs), (a.rewards, b.rewards), (a.terminated, b.terminated), (a.truncated, b.truncated)):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert a.live == b.live


def step_alike(a, b, act_size: int, steps: int = 300, after_step=lambda: None) -> None:
    """Seeded resets, ``steps`` steps with next-step reset masks (gymnasium's) and same-step
    autoresets (SB3's) every third step, then a partial reset; ``after_step`` checks more."""
    k = a.k
    assert a.reset(np.ones(k, bool), 7, None) == b.reset(np.ones(k, bool), 7, None)
    assert np.array_equal(a.obs, b.obs)
    rng = np.random.default_rng(0)
    ended = 0
    for step in range(steps):
        acts = rng.uniform(-1, 1, k * act_size)
        again = ~np.array(a.live)  # the envs that ended last time
        mask = again if again.any() else None
        autoreset = step % 3 == 0
        got = a.step(acts, mask, autoreset), b.step(acts, mask, autoreset)
        same(a, b, *got)
        after_step()
        ended += len(got[0][1])
    part = np.arange(k) % 2 == 1
    assert a.reset(part, 99, None) == b.reset(part, 99, None)
    assert np.array_equal(a.obs, b.obs)
    assert ended >= k, "the autoreset was exercised"
