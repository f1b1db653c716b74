# What happened in one finished episode. Published by sim_node on /sim/episode_stats.

uint32 episode
# Seed the episode's layout was generated from.
uint64 seed
uint32 steps
# Sum over agents and steps of the individual rewards.
float32 team_return
# Per agent, in agent-id order.
float32[] agent_returns
uint32 trash_delivered
uint32 trash_total
# Every trash delivered (the episode terminated).
bool full_clear
bool terminated
bool truncated
uint32 collisions
# FNV-1a (64 bit) over the applied joint actions, step by step (`step` as little-endian uint32,
# then one byte per agent): two runs with the same hash took the same actions.
uint64 action_hash
# Per agent: steps at which the agent's action did not arrive within the action timeout (the
# agent did nothing at those steps).
uint32[] action_timeouts
# Samples the sim rejected during the episode (unknown agent, out-of-range action,
# stale/duplicate/future step, malformed).
uint32 rejected_messages
# Wall-clock time from the first observation to the last step.
float64 wall_time_s
# Per step: time from publishing the step's observations to having every action (or the timeout).
float32[] step_latency_us
