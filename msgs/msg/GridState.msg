# Global state of the Trash-Grid world at `step` of episode `episode`.
# Published by sim_node on /sim/state once per lockstep step (step 0 = right after reset).

uint32 episode
uint32 step

# Cell codes of the 10 x 10 grid in row-major order (row 0 at the top):
# 0 empty, 1 agent, 2 small trash (a split piece reads 2 too), 3 big trash, 4 station.
uint8[100] cells

# Per agent, in agent-id order.
uint8[] agent_rows
uint8[] agent_cols
# 0 east (+col), 1 south (+row), 2 west, 3 north.
uint8[] agent_dirs
# Small trash carried (0..=3).
uint8[] agent_loads

# Trash not yet delivered (on the grid or carried).
uint8 trash_left
