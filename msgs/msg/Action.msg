# A robot's action for `step` of episode `episode`: the answer to the observation of that step.
# Published by robot_<i> on /robot_<i>/action; the sim steps when every robot's action for the
# step is in (or the action timeout passes).

uint32 episode
uint32 step
uint8 agent_id

# 0 Forward, 1 Left, 2 Right, 3 Pickup, 4 Putdown, 5 Split.
uint8 action
