# One agent's observation at `step` of episode `episode`, with the outcome of the step that led
# here. Published by sim_node on /robot_<i>/observation; read by robot_<i> and by the
# coordinator's high-level policy i only.

uint32 episode
uint32 step
uint8 agent_id

# The agent's observation vector (Trash-Grid: 58 raw integers as float32, SPEC 2.1).
float32[] obs

# Reward of the step that led here (0 at step 0).
float32 reward
bool terminated
bool truncated

# Events of the step that led here (all false / 0 at step 0).
bool picked_small
bool picked_split_piece
bool split
# Trash delivered by this agent at this step.
uint8 delivered
bool collided
bool facing_trash

# Subgoals achieved at this step: bit g set = subgoal g (0 FindTrash, 1 PickupSTrash,
# 2 PickupBTrash, 3 PutTrash).
uint8 achieved
