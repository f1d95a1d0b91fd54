experiment:
  sampling_device: cpu
  train_device: cpu
  buffer_device: cpu
  share_policy_params: true
  prefer_continuous_actions: true
  collect_with_grad: false
  parallel_collection: false
  gamma: 0.99
  lr: 5.0e-05
  adam_eps: 1.0e-06
  adam_extra_kwargs: {}
  clip_grad_norm: true
  clip_grad_val: 5.0
  soft_target_update: true
  polyak_tau: 0.005
  hard_target_update_frequency: 5
  exploration_eps_init: 0.8
  exploration_eps_end: 0.01
  exploration_anneal_frames: 1000000
  max_n_iters: null
  max_n_frames: 1000000
  on_policy_collected_frames_per_batch: 6000
  on_policy_n_envs_per_worker: 60
  on_policy_n_minibatch_iters: 45
  on_policy_minibatch_size: 400
  off_policy_collected_frames_per_batch: 6000
  off_policy_n_envs_per_worker: 60
  off_policy_n_optimizer_steps: 1000
  off_policy_train_batch_size: 128
  off_policy_memory_size: 1000000
  off_policy_init_random_frames: 0
  off_policy_use_prioritized_replay_buffer: false
  off_policy_prb_alpha: 0.6
  off_policy_prb_beta: 0.4
  evaluation: true
  render: false
  evaluation_interval: 60000
  evaluation_episodes: 10
  evaluation_deterministic_actions: true
  evaluation_static: false
  loggers:
  - csv
  project_name: benchmarl
  wandb_extra_kwargs: {}
  create_json: true
  save_folder: null
  restore_file: null
  restore_map_location: null
  checkpoint_interval: 60000
  checkpoint_at_end: true
  keep_checkpoints_num: 2
  exclude_buffer_from_checkpoint: false
algorithm:
  share_param_critic: true
  clip_epsilon: 0.2
  entropy_coef: 0.0
  critic_coef: 1.0
  loss_critic_type: l2
  lmbda: 0.9
  scale_mapping: bounded_sigmoid_1.0_2.0
  use_tanh_normal: true
  minibatch_advantage: false
task:
  max_steps: 100
  num_pursuers: 3
  num_evaders: 3
  num_obstacles: 2
  obstacle_radius: 0.2
  bound: 1.0
  observation_radius: 1.0
  full_observation_teams:
  - pursuer
  - evader
  catch_radius: 0.125
  shape_agent_rew: false
  shape_adversary_rew: false
  agents_share_rew: false
  adversaries_share_rew: true
  respawn_at_catch: false
model:
  name: radius_gnn
  topology: full
  self_loops: true
  edge_radius: 1.0
  gnn_class: torch_geometric.nn.conv.GATv2Conv
  gnn_kwargs:
    add_self_loops: false
  encoder_num_cells:
  - 256
  - 256
  - 256
  encoder_activation_class: benchmarl_gaingain.models.activations.Tanh
  position_key: null
  pos_features: 0
  exclude_pos_from_node_features: false
  position_slice:
  - 2
  - 4
  velocity_key: null
  vel_features: 0
  edge_flag_indices: null
critic_model:
  name: mlp
  num_cells:
  - 256
  - 256
  layer_class: torch.nn.Linear
  activation_class: torch.nn.Tanh
  activation_kwargs: null
  norm_class: null
  norm_kwargs: null
  num_feature_dims: 1
seed: 0
