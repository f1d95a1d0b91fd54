"""``radius_gnn``: BenchMARL's ``Gnn`` on a radius graph built with ``torch.cdist``, behind an MLP
feature encoder; the paper's GNN baseline (a graph attention network, GATv2, with [256, 256, 256]
Tanh feature encoders).

BenchMARL's ``topology=from_pos`` builds the radius graph with ``torch_geometric``'s
``radius_graph``, which needs pyg-lib or torch_cluster. Here the graph is BenchMARL's ``topology``
(``full`` or ``empty``, with ``self_loops``) with every edge between agents farther apart than
``edge_radius`` cut (distances from ``torch.cdist``, an agent at exactly ``edge_radius`` linked);
``edge_radius: null`` keeps the topology as it is. As in BenchMARL, the nodes are the agents of
the model's group, the node features are the inputs (the observation), edge attributes
([relative position, distance], [relative velocity]) come from a ``position_key`` /
``velocity_key`` of dict observations, and a centralised model mean-pools the nodes.

Positions come from ``position_key`` or, for flat observations, from ``position_slice``: the
[start, stop) indices of the agent's absolute position in its input vector (the inputs
concatenated in ``in_keys`` order, as ``attention_gain``'s ``flat`` layout reads it). A slice only
defines the graph: its positions stay in the node features and add no edge attributes, exactly
like a task whose observation has no separate position key.

Visibility flags. With ``edge_flag_indices`` (per group: the indices, in the agent's input vector,
of its flags for its teammates, in group order with the agent itself skipped; a group missing
from the dict is an error, since groups' flags sit at different indices), the edge j -> i is kept
only where agent i's flag for j is set (> 0.5), on top of the radius. In ``gaingain/
simple_tag_3v3`` a flag is 1 exactly within the 1 m observation radius, so the nominal graph is
the radius graph, while a link the task drops (``link_failure_probability``) or an agent it
takes out of play (``team_changes``) cuts the edge, as the other architectures' inputs lose that
agent. ``set_edge_flag_indices`` switches it on for an already trained model (the flags add no
parameters); ``tasks.simple_tag_3v3.teammate_flag_indices`` gives the indices.

Feature encoder. BenchMARL's ``Gnn`` is one graph convolution from the inputs straight to the
outputs. A ``model=sequence`` of ``mlp`` then ``gnn`` would give it an encoder, but the GNN layer
of a sequence sees the MLP's features, not the observation, so it could not read the positions
for the graph. The encoder (``encoder_num_cells``, ``encoder_activation_class``) is therefore
part of this model: each parameter set is ``EncodedConv`` = node-wise MLP, then the convolution,
handed to ``Gnn`` as its ``gnn_class``, so that ``Gnn`` still sizes it, gives it ``edge_dim`` and
makes one per agent when parameters are not shared.
"""

from __future__ import annotations

import functools
import importlib.resources
import inspect
import math
from dataclasses import dataclass, field
from typing import Dict, Mapping, Optional, Sequence, Type

import torch
import torch_geometric
from benchmarl.models.common import parse_model_config
from benchmarl.models.gnn import _batch_from_dense_to_ptg, Gnn, GnnConfig
from benchmarl.utils import _read_yaml_config
from tensordict import TensorDictBase
from tensordict.utils import _unravel_key_to_tuple
from torch import nn, Tensor
from torchrl.modules import MLP

YAML_PATH = importlib.resources.files("benchmarl_gaingain.conf") / "model" / "layers" / "radius_gnn.yaml"

TOPOLOGIES = ("full", "empty")


class EncodedConv(nn.Module):
    """A node-wise MLP feature encoder, then one graph convolution ``conv_class``."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        edge_dim: Optional[int] = None,
        *,
        conv_class: Type[torch_geometric.nn.MessagePassing],
        encoder_num_cells: Sequence[int],
        encoder_activation_class: Type[nn.Module],
        **conv_kwargs,
    ):
        super().__init__()
        if encoder_num_cells:
            self.encoder = MLP(
                in_features=in_channels,
                out_features=encoder_num_cells[-1],
                num_cells=list(encoder_num_cells[:-1]),
                activation_class=encoder_activation_class,
                activate_last_layer=True,
            )
            in_channels = encoder_num_cells[-1]
        else:
            self.encoder = nn.Identity()
        if edge_dim is not None:
            conv_kwargs["edge_dim"] = edge_dim
        self.conv = conv_class(in_channels=in_channels, out_channels=out_channels, **conv_kwargs)

    def forward(self, x: Tensor, edge_index: Tensor, edge_attr: Optional[Tensor] = None) -> Tensor:
        edges = {} if edge_attr is None else {"edge_attr": edge_attr}
        return self.conv(self.encoder(x), edge_index, **edges)


def _leaf(key) -> str:
    return _unravel_key_to_tuple(key)[-1]


class RadiusGnn(Gnn):
    """BenchMARL's Gnn on its ``topology`` restricted to ``edge_radius`` (see module docstring).

    Args (on top of Gnn's):
        position_slice: [start, stop) of the agent's position in its input vector, used for the
            graph when there is no ``position_key``.
        encoder_num_cells: widths of the node-wise MLP before the convolution; empty = none.
        encoder_activation_class: the encoder's activation, after every layer.
        edge_flag_indices: per group, where the agent's flags for its n_agents - 1 teammates are
            in its input vector; None: the graph does not read flags.
    """

    def __init__(
        self,
        position_slice: Optional[Sequence[int]],
        encoder_num_cells: Sequence[int],
        encoder_activation_class: Type[nn.Module],
        gnn_class: Type[torch_geometric.nn.MessagePassing],
        gnn_kwargs: Optional[dict],
        edge_flag_indices: Optional[Dict[str, Sequence[int]]] = None,
        **kwargs,
    ):
        self.position_slice = None if position_slice is None else slice(*position_slice)
        self.edge_flag_indices = None
        if edge_flag_indices is not None:
            group = kwargs["agent_group"]
            if group not in edge_flag_indices:
                raise ValueError(
                    f"radius_gnn edge_flag_indices has no entry for group {group!r} (entries for "
                    f"{sorted(edge_flag_indices)}): give every group the indices of its teammate flags"
                )
            self.edge_flag_indices = list(edge_flag_indices[group])
        self.conv_takes_edges = "edge_dim" in inspect.getfullargspec(gnn_class).args
        encoded_conv = functools.partial(
            EncodedConv,
            conv_class=gnn_class,
            encoder_num_cells=list(encoder_num_cells),
            encoder_activation_class=encoder_activation_class,
        )
        # Gnn writes in_channels/out_channels into gnn_kwargs; a copy keeps the config's dict clean.
        super().__init__(gnn_class=encoded_conv, gnn_kwargs=dict(gnn_kwargs or {}), **kwargs)

    def _perform_checks(self):
        super()._perform_checks()
        leaves = [_leaf(key) for key in self.in_keys]
        for name, key in (("position_key", self.position_key), ("velocity_key", self.velocity_key)):
            if key is not None and key not in leaves:
                raise ValueError(
                    f"radius_gnn {name}={key!r} is not one of the model's inputs {self.in_keys}"
                )
        if (self.position_key is not None or self.velocity_key is not None) and not self.conv_takes_edges:
            raise ValueError(
                "radius_gnn: position_key/velocity_key give edge attributes, but gnn_class takes no "
                "edge_dim; use one that does (e.g. torch_geometric.nn.conv.GATv2Conv)"
            )
        size = self._node_input_size()
        if self.position_slice is not None and self.position_slice.stop > size:
            raise ValueError(
                f"radius_gnn position_slice=[{self.position_slice.start}, {self.position_slice.stop}] "
                f"reaches past the input vector of size {size} (inputs {self.in_keys})"
            )
        self._check_edge_flag_indices()

    def set_edge_flag_indices(self, indices: Optional[Sequence[int]]) -> None:
        """Reads the graph's edges from these teammate flags from now on (None: stop)."""
        self.edge_flag_indices = None if indices is None else list(indices)
        self._check_edge_flag_indices()

    def _check_edge_flag_indices(self) -> None:
        indices = self.edge_flag_indices
        if indices is None:
            return
        size = self._node_input_size()
        if len(indices) != self.n_agents - 1 or not all(isinstance(i, int) and 0 <= i < size for i in indices):
            raise ValueError(
                f"radius_gnn edge_flag_indices={indices!r}: expected {self.n_agents - 1} indices (one per "
                f"teammate) in [0, {size}) of the input vector (inputs {self.in_keys})"
            )

    def _node_input_size(self) -> int:
        return sum(
            spec.shape[-1]
            for key, spec in self.input_spec.items(True, True)
            if _leaf(key) not in (self.position_key, self.velocity_key)
        )

    def _forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        graph = self.graph(tensordict)
        batch_size = tensordict.get(self.in_keys[0]).shape[:-2]
        n_nodes = math.prod(batch_size) * self.n_agents  # the agents, not the sink node
        conv_inputs = {"x": graph.x, "edge_index": graph.edge_index}
        if graph.edge_attr is not None:
            conv_inputs["edge_attr"] = graph.edge_attr
        # [*batch, parameter sets, agents, features]
        per_set = torch.stack(
            [
                gnn(**conv_inputs)[:n_nodes].view(*batch_size, self.n_agents, self.output_features)
                for gnn in self.gnns
            ],
            dim=-3,
        )
        if self.centralised:
            out = per_set.mean(dim=-2)  # mean pooling over the nodes, one output per parameter set
            out = out.squeeze(-2) if self.share_params else out
        elif self.share_params:
            out = per_set.squeeze(-3)
        else:  # agent i's own parameter set, read at its own node
            out = per_set.diagonal(dim1=-3, dim2=-2).transpose(-1, -2)
        tensordict.set(self.out_key, out)
        return tensordict

    def graph(self, tensordict: TensorDictBase) -> torch_geometric.data.Batch:
        """The batched graph of the group's agents: node b * n_agents + i is agent i of batch
        element b; an edge (source, target) carries a message from source to target. With an
        edge_radius or edge flags, one more node, the last, receives the edges cut."""
        inputs = {_leaf(key): tensordict.get(key) for key in self.in_keys}
        pos = inputs.pop(self.position_key) if self.position_key is not None else None
        vel = inputs.pop(self.velocity_key) if self.velocity_key is not None else None
        features = torch.cat(list(inputs.values()), dim=-1)
        positions = pos if pos is not None else features[..., self.position_slice]
        if pos is not None and not self.exclude_pos_from_node_features:
            features = torch.cat([features, pos], dim=-1)
        if vel is not None:
            features = torch.cat([features, vel], dim=-1)
        graph = _batch_from_dense_to_ptg(
            x=features, edge_index=self.edge_index, self_loops=self.self_loops, pos=pos, vel=vel
        )
        receives = None  # [B * n, n]: row b * n + i, column j: agent i of batch element b hears agent j
        if self.edge_radius is not None:
            receives = self._within_radius(positions)
        if self.edge_flag_indices is not None:
            flagged = self._flagged(features)
            receives = flagged if receives is None else receives & flagged
        if receives is not None:
            self._cut_edges(graph, receives)
        return graph

    def _within_radius(self, positions: Tensor) -> Tensor:
        n = self.n_agents
        # cdist's matrix-product form (used from 25 agents on) loses precision for close points;
        # the direct form keeps edges at the radius decided like the scenario's vector norms.
        distance = torch.cdist(
            positions.reshape(-1, n, positions.shape[-1]),
            positions.reshape(-1, n, positions.shape[-1]),
            compute_mode="donot_use_mm_for_euclid_dist",
        )
        # Node b * n + i is agent i of batch element b, so row b * n + i of [B * n, n] holds its distances.
        return (distance <= self.edge_radius).view(-1, n)

    def _flagged(self, features: Tensor) -> Tensor:
        n = self.n_agents
        flags = features[..., self.edge_flag_indices].reshape(-1, n, n - 1) > 0.5  # teammates, self skipped
        # Column j of agent i's row is teammate j: flag j while j < i, flag j - 1 after i; i hears itself.
        j = torch.arange(n, device=features.device)
        skipped = (j.unsqueeze(0) - (j.unsqueeze(0) > j.unsqueeze(1)).long()).clamp(max=n - 2)  # [i, j]
        heard = flags.gather(-1, skipped.expand(flags.shape[0], n, n)) if n > 1 else flags.new_ones(flags.shape[0], 1, 1)
        return (heard | torch.eye(n, dtype=torch.bool, device=features.device)).view(-1, n)

    def _cut_edges(self, graph: torch_geometric.data.Batch, receives: Tensor):
        n = self.n_agents
        source, target = graph.edge_index
        # Dropping the edges would give data-dependent shapes, which torch.vmap (torchrl's GAE
        # runs the critic under it) rejects; they are rewired to a sink node appended after the
        # agents instead, whose output is discarded, so no agent receives their messages.
        sink = graph.x.shape[0]
        graph.edge_index = torch.stack([source, torch.where(receives[target, source % n], target, sink)])
        graph.x = torch.cat([graph.x, graph.x.new_zeros(1, graph.x.shape[-1])])


@dataclass
class RadiusGnnConfig(GnnConfig):
    """Config of :class:`RadiusGnn`; defaults in ``conf/model/layers/radius_gnn.yaml``."""

    edge_radius: Optional[float] = 1.0
    position_slice: Optional[Sequence[int]] = None
    encoder_num_cells: Sequence[int] = field(default_factory=lambda: [256, 256, 256])
    encoder_activation_class: Type[nn.Module] = nn.Tanh
    edge_flag_indices: Optional[Dict[str, Sequence[int]]] = None

    def __post_init__(self):
        if self.topology not in TOPOLOGIES:
            raise ValueError(
                f"RadiusGnnConfig.topology={self.topology!r}: expected one of {TOPOLOGIES} (edges "
                "within edge_radius are kept; 'from_pos' needs torch_cluster, use 'full')"
            )
        if self.edge_radius is not None and not self.edge_radius >= 0:
            raise ValueError(
                f"RadiusGnnConfig.edge_radius={self.edge_radius!r}: expected a distance >= 0 or "
                "None (the topology unrestricted)"
            )
        if self.position_slice is not None:
            bounds = list(self.position_slice)
            if len(bounds) != 2 or not 0 <= bounds[0] < bounds[1]:
                raise ValueError(
                    f"RadiusGnnConfig.position_slice={self.position_slice!r}: expected [start, stop) "
                    "with 0 <= start < stop"
                )
            if self.position_key is not None:
                raise ValueError(
                    f"RadiusGnnConfig: position_key={self.position_key!r} and position_slice={bounds} "
                    "both give the positions; set one"
                )
            if self.edge_radius is None:
                raise ValueError(
                    f"RadiusGnnConfig.position_slice={bounds} is read only with a finite edge_radius"
                )
        elif self.edge_radius is not None and self.position_key is None:
            raise ValueError(
                f"RadiusGnnConfig.edge_radius={self.edge_radius} needs the agents' positions: set "
                "position_key (dict observations) or position_slice (flat ones), or edge_radius=None"
            )
        if self.edge_flag_indices is not None and (
            not isinstance(self.edge_flag_indices, Mapping)
            or any(not isinstance(i, int) or i < 0 for v in self.edge_flag_indices.values() for i in v)
        ):
            raise ValueError(
                f"RadiusGnnConfig.edge_flag_indices={self.edge_flag_indices!r}: expected a dict group -> "
                "list of non-negative ints (each group's flags for its teammates) or None"
            )
        if any(not isinstance(c, int) or c <= 0 for c in self.encoder_num_cells):
            raise ValueError(
                f"RadiusGnnConfig.encoder_num_cells={self.encoder_num_cells!r}: expected a list of "
                "positive ints (empty: no encoder)"
            )

    @staticmethod
    def associated_class():
        return RadiusGnn

    @classmethod
    def get_from_yaml(cls, path: Optional[str] = None) -> "RadiusGnnConfig":
        """Loads the config from ``path``, by default this package's radius_gnn.yaml."""
        return cls(**parse_model_config(_read_yaml_config(str(path or YAML_PATH))))
