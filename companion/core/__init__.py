"""The paper's planner: pure numpy, batch-first (leading axis = episodes x drones), no I/O."""

from companion.core.actions import MOVE_ACTIONS, N_ACTIONS, UNIT_MOVES, Action
from companion.core.geometry import (
    all_in_zone,
    distance_to_segments,
    in_zone,
    points_in_rings,
    ring_segments,
)
from companion.core.planner import (
    EXPLOIT,
    EXPLORE,
    NO_ACTION,
    Decision,
    PlannerParams,
    PlannerState,
    eq9,
    initial_state,
    step,
)
from companion.core.reward import (
    Observation,
    RewardParams,
    f1_zone,
    f2_obstacles,
    f3_drones,
    potential,
)

__all__ = [
    "EXPLOIT",
    "EXPLORE",
    "MOVE_ACTIONS",
    "NO_ACTION",
    "N_ACTIONS",
    "UNIT_MOVES",
    "Action",
    "Decision",
    "Observation",
    "PlannerParams",
    "PlannerState",
    "RewardParams",
    "all_in_zone",
    "distance_to_segments",
    "eq9",
    "f1_zone",
    "f2_obstacles",
    "f3_drones",
    "in_zone",
    "initial_state",
    "points_in_rings",
    "potential",
    "ring_segments",
    "step",
]
