# `task=gaingain/perimeter_defence`: the multi-team perimeter-defence game (after the paper's
# Fig. 1); tasks/perimeter_defence.py documents the game, the observation layout and the rewards.
# attention_gain reads it with its perimeter_defence token layout (token_layout auto picks it).

# Episode length (a VMAS time-out), steps of dt = 0.1 s.
max_steps: 100
# The protected disc at the origin (metres); the arena is [-arena_bound, arena_bound]^2.
protected_radius: 0.5
arena_bound: 3.0
# An interception: an attacker within capture_radius of a defender or patroller.
capture_radius: 0.15
# Robustness hooks (off): each pair's link down with this probability at every step, and
# per-team schedules {team: [[step, n_active], ...]} of how many agents are active.
link_failure_probability: 0.0
team_changes: {}

# 2 to 6 teams; a team's role is the first word of its name (attacker, defender, patroller,
# scout), e.g. add `+task.teams.attacker_fast={n_agents: 2, max_speed: 1.2}`. Fields left out
# take the role's defaults (ROLE_DEFAULTS in tasks/perimeter_defence.py), which these repeat.
# u_range bounds the force; with VMAS's drag the terminal speed is 0.4 u_range / mass (max_speed
# clamps it). Rewards per team step: breach, interception and detection events times their
# weights, minus `shaping` x a distance and `control_cost` x mean |u|^2 / u_range^2.
teams:
  attacker:
    n_agents: 4
    radius: 0.05
    mass: 1.0
    max_speed: 0.8
    u_range: 2.0
    sensing_radius: 1.0
    spawn_radius: [1.5, 2.0]
    breach_reward: 10.0
    interception_reward: -5.0
    detection_reward: -0.1
    shaping: 0.1
    control_cost: 0.01
  defender:
    n_agents: 3
    radius: 0.075
    mass: 1.5
    max_speed: 0.9
    u_range: 3.0
    sensing_radius: 1.0
    spawn_radius: [0.6, 0.8]
    breach_reward: -10.0
    interception_reward: 10.0
    detection_reward: 0.0
    shaping: 0.1
    control_cost: 0.02
  patroller:
    n_agents: 2
    radius: 0.06
    mass: 1.0
    max_speed: 1.0
    u_range: 2.5
    sensing_radius: 1.0
    spawn_radius: [1.0, 1.3]
    breach_reward: -5.0
    interception_reward: 10.0
    detection_reward: 0.0
    shaping: 0.1
    control_cost: 0.01
  scout:
    n_agents: 2
    radius: 0.04
    mass: 0.5
    max_speed: 1.5
    u_range: 2.0
    sensing_radius: 1.5
    spawn_radius: [1.8, 2.4]
    breach_reward: -5.0
    interception_reward: 0.0
    detection_reward: 1.0
    shaping: 0.1
    control_cost: 0.005
