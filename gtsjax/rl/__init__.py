"""Off-policy learners (SAC, TD3), their networks, checkpoints and benchmarks."""

from gtsjax.replay.buffer import ReplayState, Transition
from gtsjax.rl.checkpoint import CheckpointError, read_metadata, restore, save
from gtsjax.rl.networks import GTS_ACTION_SCALE, to_env_action, to_policy_action
from gtsjax.rl.sac import SACConfig, SACState, reset_exploration, sac_act, sac_init, sac_update
from gtsjax.rl.td3 import TD3Config, TD3State, td3_act, td3_init, td3_update

__all__ = [
    "CheckpointError", "GTS_ACTION_SCALE", "ReplayState", "SACConfig", "SACState", "TD3Config",
    "TD3State", "Transition", "read_metadata", "reset_exploration", "restore", "sac_act", "sac_init",
    "sac_update", "save", "td3_act", "td3_init", "td3_update", "to_env_action", "to_policy_action",
]
