name: attention_gain

# Hidden widths of the self-attention layers of eq:layers (W = len(num_cells) + 1 layers;
# the last one outputs one U x X gain block per neighbour token).
num_cells: [64, 64]
# Activations of eq:layers: beta on queries/keys/values, chi after attention, psi after D_w.
# The package's Tanh is torch.nn.Tanh computed through the logistic function, several times
# faster on CPUs where torch's tanh is slow (models/activations.py); any torch.nn class works.
beta_class: benchmarl_gaingain.models.activations.Tanh
chi_class: benchmarl_gaingain.models.activations.Tanh
psi_class: benchmarl_gaingain.models.activations.Tanh

# Neighbours are tokens within this distance of the agent; null = every token is a neighbour.
comm_radius: null
# How observations become tokens: auto | simple_tag | flat | structured (see README).
token_layout: auto
# flat layout only: [start, stop) of the agent's absolute position inside its observation.
position_slice: null
# Features of the last layer's queries, keys and values (its A_W, B_W, C_W; D_W maps them to the
# U x X gain block, as eq:layers allows). null: U x X, the last attention as narrow as a gain
# block. In the LQR game (U x X = 1) that one feature is a bottleneck: trained through the known
# model it stalls 29% above the best gain of its class, and 64 features get within 5%
# (results/lqr/README.md). null keeps the architecture every committed policy was trained with.
gain_layer_width: null
# Start every gain block at zero (u = 0) instead of a random gain: a stable closed loop at
# iteration 0 whatever the dynamics.
zero_init_gains: true
# Relayed neighbour states (simple_tag_3v3, decentralised actors): an agent also gets what the
# teammates it senses within comm_radius sense, each entity once; see models/relay.py.
relay_teammates: false
# Stochastic actors: learn the exploration scale with the head psi (eq:stochastic_regulator), or
# false: fix it at the algorithm's scale_mapping bias (e.g. biased_softplus_0.3 -> 0.3).
learn_scale: true
