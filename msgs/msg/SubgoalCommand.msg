# The coordinator's subgoal for one robot at `step` of episode `episode`.
# Published on /robot_<i>/subgoal once per step after that robot's SubgoalStatus; the robot acts
# on it. A robot that hears nothing within its subgoal timeout keeps its current subgoal.

# Why the subgoal is what it is.
# The previous subgoal goes on (not achieved, interval not reached, no adaptive trigger).
uint8 REASON_CONTINUE=0
# The robot had no subgoal yet in this episode.
uint8 REASON_INITIAL=1
# The previous subgoal was achieved.
uint8 REASON_ACHIEVED=2
# The previous subgoal ran for C steps.
uint8 REASON_INTERVAL=3
# The adaptive trigger (paper Algorithm 1) fired.
uint8 REASON_ADAPTIVE=4

uint32 episode
uint32 step
uint8 agent_id
uint8 subgoal
uint8 reason
