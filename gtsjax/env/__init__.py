"""The racing env: world layout, reset/step, the paper's rewards (Eq. 1 and 2), scenarios."""

from gtsjax.env.rewards import RewardParams, overtaking_reward, racing_reward
from gtsjax.env.sharded import ShardedEnv
from gtsjax.env.world import DT, Env, EnvParams, ScenarioParams, WorldState, make_scenario

# Registers "gtsjax/Racing-v0" with Gymnasium (gymnasium.make / make_vec); the adapters are thin
# wrappers over Env (docs/architecture.md).
from gtsjax.env.gymnasium_env import GtsEnv, GtsVectorEnv  # noqa: E402

__all__ = ["RewardParams", "overtaking_reward", "racing_reward", "DT", "Env", "EnvParams",
           "ScenarioParams", "ShardedEnv", "WorldState", "make_scenario", "GtsEnv", "GtsVectorEnv"]
