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
# (|x_i - x_j| < proximity_radius). The cost is masked by the same graph (the paper's rule).
graph: known
proximity_radius: 0.2
# x_i(0) ~ U[-initial_state_bound, initial_state_bound]; the paper: 0.1.
initial_state_bound: 0.1
# Give each agent the normalised time step k / K (a feature of its own token, multiplied by no
# gain), so that its gains can vary with time; the paper's policy is time-invariant (false).
observe_time: false
# Rewards are -reward_scale * c(k) / N; the scale only sizes the learning signal.
reward_scale: 1.0
# team: every agent gets c(k) / N; own_terms: agent i gets the terms of c(k) with its state or
# action (tasks/lqr_game.py explains the trade).
reward_split: team
# The global state that critics read holds every x_i / critic_state_scale (and k / K). Fed x of
# about 0.05, BenchMARL's tanh MLP critic is nearly linear in x and fits the value's dependence
# on the state slowly; the initial state bound (0.1) makes x of order 1 (results/lqr/critic_fit).
critic_state_scale: 1.0
# VMAS clamps actions to [-u_range, u_range]; far above what the game needs.
u_range: 10.0
