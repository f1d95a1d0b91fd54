# `model=attention_gain`: the attention feedback gain as the whole model.
# The card's command `python -m benchmarl.run model=attention_gain task=...` names no
# algorithm; stock BenchMARL requires one, so this config makes MAPPO the default.
# An `algorithm=...` on the command line still wins.
defaults:
  - layers/attention_gain@_here_
  - override /algorithm@_global_.algorithm: mappo
  - _self_
