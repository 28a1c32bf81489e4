"""The three-stage curriculum (paper Sec. III-C, Fig. 2).

Stage 1: racing alone, Eq. (1). Stage 2: one built-in-AI car 200 m ahead, Eq. (2) with
c_w = c_c = 0.005. Stage 3: the same with larger collision weights (Agent3: 0.01). Between stages
only traced parameters change (reward weights, the scenario's active-opponent mask), so nothing
recompiles; the replay buffer is kept (FIFO: racing data is gradually replaced) and the exploration
term is re-initialised (SAC's entropy temperature and the policy's log-std head).
"""

from __future__ import annotations

import dataclasses

from gtsjax.env import Env, RewardParams


@dataclasses.dataclass(frozen=True)
class Stage:
    """One curriculum stage.

    name: label; transitions: how many transitions (all egos) this stage lasts;
    scenario: start configuration ('stage1', 'stage2', 'stage3', 'A', 'B');
    c_w, c_c, c_r, c_d: reward weights (c_c = c_r = 0 gives Eq. (1));
    wall_margin: the wall penalty also applies within this distance of a wall, m (0: the paper's,
    contact only; `RewardParams.wall_margin`);
    reset_exploration: re-initialise SAC's exploration term on entering this stage (the paper's
    rule at a curriculum switch; False for a mere reward-weight change within a stage).
    """

    name: str
    transitions: int
    scenario: str = "stage1"
    c_w: float = 0.005
    c_c: float = 0.0
    c_r: float = 0.0
    c_d: float = 100.0
    reset_exploration: bool = True
    wall_margin: float = 0.0

    @property
    def reward(self) -> RewardParams:
        """This stage's reward weights as the env's RewardParams."""
        return RewardParams.overtaking(self.c_w, self.c_c, self.c_r, self.c_d, self.wall_margin)


def paper_curriculum(stage1: int, stage2: int, stage3: int = 0, agent: int = 3) -> list[Stage]:
    """The paper's agents: Agent1 = stages 1-2; Agent2 = 3 stages with c = 0.005 throughout;
    Agent3 = 3 stages with c_w = c_c = 0.01 in stage 3."""
    st = [Stage("stage1", stage1, "stage1", c_w=0.005),
          Stage("stage2", stage2, "stage2", c_w=0.005, c_c=0.005, c_r=1.0)]
    if agent >= 2 and stage3 > 0:
        c3 = 0.01 if agent == 3 else 0.005
        st.append(Stage("stage3", stage3, "stage3", c_w=c3, c_c=c3, c_r=1.0))
    return st


def standard_sac(transitions: int) -> list[Stage]:
    """The paper's baseline: the overtaking reward from scratch, no curriculum."""
    return [Stage("overtaking", transitions, "stage2", c_w=0.005, c_c=0.005, c_r=1.0)]


def stage_params(env: Env, track, stage: Stage, driver_params=None, max_steps: int = 1000, vehicle=None):
    """EnvParams for a stage (same pytree structure for every stage of one env); `vehicle`: every
    car's parameters, the learning cars' and the opponents' (None: audi_tt_cup)."""
    return env.default_params(track, scenario=stage.scenario, reward=stage.reward, driver=driver_params,
                              max_steps=max_steps, vehicle=vehicle)
