name: radius_gnn

# The graph: BenchMARL's topology (full or empty, with self_loops) with the edges between agents
# farther apart than edge_radius (metres) removed; null keeps the topology unrestricted.
topology: full
self_loops: true
edge_radius: 1.0

# The graph layer, GATv2 as in the paper. GATv2Conv adds self loops on its own by default;
# off here, so that self_loops above decides. heads > 1 needs concat: false (one output per node).
gnn_class: torch_geometric.nn.conv.GATv2Conv
gnn_kwargs:
  add_self_loops: false

# Node-wise feature encoder before the graph layer (the paper's [256, 256, 256], Tanh: the
# package's, models/activations.py);
# [] = none, the graph layer reads the inputs directly as in BenchMARL's gnn.
encoder_num_cells: [256, 256, 256]
encoder_activation_class: benchmarl_gaingain.models.activations.Tanh

# Where the positions for the graph come from: position_key names a dict-observation entry (it
# then also gives edge attributes [relative position, distance], as in BenchMARL's gnn);
# position_slice is [start, stop) of the position in a flat observation (graph only, the position
# stays in the node features). [2, 4] is the own position in gaingain/simple_tag_3v3 and VMAS
# simple_tag ([own vel, own pos, ...]); other tasks need their own (null with a position_key).
position_key: null
pos_features: 0
exclude_pos_from_node_features: false
position_slice: [2, 4]
velocity_key: null
vel_features: 0

# Per group, the indices in the agent's observation of its visibility flags for its teammates
# (group order, itself skipped): an edge j -> i is kept only where agent i's flag for j is set;
# e.g. {pursuer: [12, 17], evader: [27, 32]} (tasks.simple_tag_3v3.teammate_flag_indices). null: no flags.
edge_flag_indices: null
