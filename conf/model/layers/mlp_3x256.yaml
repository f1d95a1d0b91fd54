# The paper's MLP baseline: BenchMARL's mlp with hidden widths [256, 256, 256] and Tanh
# (`model=layers/mlp_3x256`; BenchMARL's own layers/mlp has [256, 256]). Its Tanh is the package's,
# as in the attention gain and the GNN, so the sweep's architectures compute tanh alike
# (models/activations.py).
name: mlp

num_cells: [256, 256, 256]
layer_class: torch.nn.Linear

activation_class: benchmarl_gaingain.models.activations.Tanh
activation_kwargs: null

norm_class: null
norm_kwargs: null

num_feature_dims: 1
