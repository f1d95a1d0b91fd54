# @package _global_
# The paper's 3v3 Simple Tag training sweep: {MAPPO, MADDPG} x {ours, MLP, GNN}, both teams
# trained at once with BenchMARL's default hyperparameters.
#
#   python -m benchmarl.run +sweep=simple_tag_3v3                       # one run after another
#   python -m benchmarl.run +sweep=simple_tag_3v3 hydra/launcher=joblib # spread over local cores
#   python -m benchmarl.run +sweep=simple_tag_3v3 hydra/launcher=submitit_slurm  # a cluster
#
# The paper trains 3e6 frames per run (the default here); pass experiment.max_n_frames=... for
# a smaller budget, and experiment.restore_file=<checkpoint> to resume a run.
#
# One run of the sweep with MAPPO-only settings (the equal-budget runs bound the exploration
# scale with algorithm.scale_mapping=bounded_sigmoid_1.0_2.0, a field MADDPG does not have, so it
# cannot go in this file): hydra.mode=RUN algorithm=mappo model=<model> algorithm.scale_mapping=...
# hydra.run.dir=<folder> (results/simple_tag/equal_budget/README.md).
#
# Deviation from BenchMARL's defaults: each 6000-frame batch is collected as 60 environments x
# 100 steps instead of 10 x 600. An episode lasts 100 steps, so both are 60 whole episodes of the
# same policy (the same data distribution) and only the number of VMAS calls drops, 6x
# (bench/collection_shape.py, results/bench/). Threads: every architecture trains faster on both
# of this machine's cores (torch's default), ours included since its attention is two batched
# products instead of torch's fused kernel, which slowed down with a second thread
# (results/bench/README.md).
defaults:
  - override /task: gaingain/simple_tag_3v3

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/simple_tag_3v3/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:runtime.choices.algorithm}_${hydra:runtime.choices.model}
  sweeper:
    params:
      algorithm: mappo,maddpg
      model: attention_gain,layers/mlp_3x256,layers/radius_gnn

experiment:
  max_n_frames: 3_000_000
  # MADDPG's exploration noise anneals over these frames, BenchMARL's max_n_frames / 3 of the
  # paper's 3e6, written out: a run launched with a smaller max_n_frames (or stopped and
  # resumed) stays on the paper's schedule instead of annealing faster.
  exploration_anneal_frames: 1_000_000
  checkpoint_interval: 60_000
  checkpoint_at_end: true
  evaluation_interval: 60_000
  render: false
  loggers: [csv]
  on_policy_n_envs_per_worker: 60
  off_policy_n_envs_per_worker: 60
