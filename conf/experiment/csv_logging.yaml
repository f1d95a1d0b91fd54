# BenchMARL's base experiment, logging to CSV only: its default loggers [csv, wandb] need wandb,
# which a fresh install of benchmarl-gaingain does not have. `model=attention_gain` selects
# this experiment (see conf/model/attention_gain.yaml); experiment.loggers=[csv,wandb] on the
# command line, or experiment=base_experiment, brings wandb back.
defaults:
  - base_experiment
  - _self_

loggers: [csv]
