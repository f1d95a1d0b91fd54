# `task=gaingain/unicycle_navigation`: the multi-robot navigation game of the paper's Section
# subsec:ilqr_results (tasks/unicycle_navigation.py documents dynamics, cost, reward, observations).
# Centralised critics read the global `state` (every robot's world-frame game state and the
# elapsed time), so BenchMARL's default MLP critic works. Every robot has its own reward: give
# MAPPO one value per robot with `algorithm.share_param_critic=false`.

# The game's preset (tasks/unicycle_navigation.py, GAMES): `paper` (the paper's and the authors'
# game: M = I, M_K = 100 I, uniform starts/goals in a square of side N, heading 0, controls +-1)
# or `grid` (the project's first game: any final heading, grid arena, wider control bounds).
game: paper
# The horizon K: the game ends (terminates) after this many steps of dt = 0.05 s.
max_steps: 100
# N robots, one per team, all in the BenchMARL group "robots" with a shared policy.
n_agents: 7
# null: random instances (seeds 0 .. random_pool_size - 1, drawn per env at every reset);
# an int or a list: fixed instances (the game's generator, seed by seed), env e plays seeds[e % len].
instance_seeds: null
random_pool_size: 4096
# Robots observe the others within this distance (r_comm = d_prox = 0.5 m in the paper).
comm_radius: 0.5
# beta of the proximity cost beta (d - d_prox)^2 for d < d_prox. 200 is the public DP-iLQR code's
# weight; 1e4 keeps DP-iLQR's plans millimetres from d_prox, but MAPPO did not learn with it.
proximity_weight: 200.0
# true: each robot also observes the time to go (K - k) / K (own_features), so its gains can vary
# with time; false is the paper's time-invariant policy.
observe_time: false
# `body`: each robot observes in its own frame (forward/lateral goal error, speed, heading error
# where the game weighs the heading); `world`: differences of world-frame states, the authors'
# input (on the paper game MAPPO did not learn from it: results/navigation/paper/README.md).
observation_frame: body
