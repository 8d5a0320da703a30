"""valex: actors for validity-based exploration training (see the project README).

Importing the package registers valex's own Gymnasium ids (docs/design.md §6) with string entry
points, so that ``gym.make("valex/RoundaboutOneCar-v0")`` works after ``import valex`` while
highway-env is imported only when a scenario is actually made.
"""

__version__ = "0.1.0"

REMOTE_ID = "valex/Remote-v0"
SLEEP_ID = "valex/Sleep-v0"
ROUNDABOUT_IDS = {"valex/RoundaboutOneCar-v0": 1, "valex/RoundaboutTwoCars-v0": 2}


def register_envs() -> None:
    """Register the roundabout scenarios, ``valex/Remote-v0`` and ``valex/Sleep-v0`` (idempotent; a
    no-op without gymnasium)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:
        return
    for env_id, cars in ROUNDABOUT_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="valex.scenarios.roundabout:RoundaboutEnv", kwargs={"cars": cars})
    if REMOTE_ID not in registry:  # an env served by `valex serve-env`; the server applies any time limit
        register(
            id=REMOTE_ID,
            entry_point="valex.envserver.client:RemoteEnv",
            vector_entry_point="valex.envserver.vector:RemoteVectorEnv",  # gymnasium.make_vec: one session of K
        )
    if SLEEP_ID not in registry:  # a step costing wall time, not CPU: simulated actor hosts (bench/perf/scaling.py)
        register(id=SLEEP_ID, entry_point="valex.sleep_env:SleepEnv")


register_envs()


def __getattr__(name: str):
    """``valex.RemoteVectorEnv`` (and ``valex.RemoteEnv``), imported on first use: zenoh is not
    loaded by ``import valex``."""
    if name == "RemoteVectorEnv":
        from .envserver.vector import RemoteVectorEnv

        return RemoteVectorEnv
    if name == "RemoteEnv":
        from .envserver.client import RemoteEnv

        return RemoteEnv
    raise AttributeError(f"module 'valex' has no attribute {name!r}")
