# `task=gaingain/simple_tag_3v3`: the 3 v 3 pursuit-evasion game of the paper's Section
# subsec:marl_results (tasks/simple_tag_3v3.py documents the game and the observation layout).

# Episode length K (a VMAS time-out).
max_steps: 100
num_pursuers: 3
num_evaders: 3
# Circular obstacles (VMAS landmarks) of this radius, in metres.
num_obstacles: 2
obstacle_radius: 0.2
# The arena is [-bound, bound]^2 metres.
bound: 1.0
# Other agents farther than this (metres) are zeroed in an agent's observation, flag included.
observation_radius: 1.0
# Teams whose agents observe every agent, without the radius: [pursuer, evader] trains the
# paper's centralized MLP baseline (architecture "<model>_global"); [] is the local game.
full_observation_teams: []
# A catch is a pursuer-evader distance <= catch_radius (metres), the paper's evaluation metric.
catch_radius: 0.125
# simple_tag's distance shaping, as in the paper: evaders gain 0.1 x their summed distances to
# the pursuers, pursuers lose 0.1 x the distance to their nearest evader (plus the catch rewards).
shape_agent_rew: true
shape_adversary_rew: true
# simple_tag's defaults: the pursuers share their team reward, the evaders do not.
agents_share_rew: false
adversaries_share_rew: true
respawn_at_catch: false
