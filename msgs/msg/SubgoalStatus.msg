# A robot's report on its subgoal after reading the observation of `step`.
# Published by robot_<i> on /robot_<i>/subgoal_status; read by the coordinator, which answers
# with a SubgoalCommand for the same step.

# `subgoal` before the robot has been given one in this episode.
uint8 NO_SUBGOAL=255

uint32 episode
uint32 step
uint8 agent_id

# The subgoal the robot pursued up to this step (0 FindTrash, 1 PickupSTrash, 2 PickupBTrash,
# 3 PutTrash), or NO_SUBGOAL.
uint8 subgoal
# The observation of `step` reports `subgoal` achieved.
bool achieved
# Steps the robot has acted under `subgoal` since it was set.
uint32 steps_active
