# `model=attention_gain`: the attention feedback gain as the whole model.
# The card's command `python -m benchmarl.run model=attention_gain task=...` must run on a fresh
# install as written. Stock BenchMARL requires an algorithm and logs to [csv, wandb] (wandb is
# not installed with this package), so this config makes MAPPO the default algorithm and
# `experiment=csv_logging` (BenchMARL's base experiment with loggers [csv]) the default
# experiment. `algorithm=...`, `experiment=...` or `experiment.loggers=[...]` on the command
# line still win.
defaults:
  - layers/attention_gain@_here_
  - override /algorithm@_global_.algorithm: mappo
  - override /experiment@_global_.experiment: csv_logging
  - _self_
