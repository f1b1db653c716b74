# The goal mixer's joint value at `step`: Q_tot(o, g | s) over the robots' chosen subgoals.
# Published by the coordinator on /coordinator/q_tot, for tools.

uint32 episode
uint32 step
float32 q_tot
# Per agent, in agent-id order: the chosen subgoal and its value Q_i(o_i, g_i).
uint8[] subgoals
float32[] agent_q
