# `task=gaingain/lqr_game`: the distributed LQR game of the paper's Section subsec:lqr_results
# (tasks/lqr_game.py documents the dynamics, the cost split and the graphs).

# The horizon K: the game ends (terminates) after this many steps.
max_steps: 30
# N teams of one agent, with agent_state_dim-dimensional states and agent_action_dim actions.
n_agents: 5
agent_state_dim: 1
agent_action_dim: 1
# Seed of the game instance (b, M(k), R(k), W(k)); initial states and noise vary per episode.
instance_seed: 0
# Whom an agent observes: "known" (the instance's sparse W(k)) or "proximity"
# (|x_i - x_j| < proximity_radius). The cost is masked by the known W(k) in both.
graph: known
proximity_radius: 0.2
# VMAS clamps actions to [-u_range, u_range]; far above what the game needs.
u_range: 10.0
