"""The paper's five grid actions and their unit moves in the local NED frame."""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray


class Action(IntEnum):
    """Grid actions. The numeric order is the tie-break order of argmax: hold first."""

    HOLD = 0
    EAST = 1
    WEST = 2
    NORTH = 3
    SOUTH = 4


N_ACTIONS = len(Action)

#: Unit move of each action as (north, east), shape (5, 2). North is +x, east is +y (NED).
UNIT_MOVES: NDArray[np.float64] = np.array(
    [[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.0]], dtype=np.float64
)
UNIT_MOVES.setflags(write=False)

#: The four move actions explored in S1, in their sequential order.
MOVE_ACTIONS = (Action.EAST, Action.WEST, Action.NORTH, Action.SOUTH)
