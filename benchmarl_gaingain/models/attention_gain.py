"""The attention feedback gain: a BenchMARL ``Model`` for distributed nonlinear feedback gains.

For agent l with neighbour tokens p in N^l (see ``tokens.py``), self-attention layers
(eq:layers) produce one U x X gain block k^{l,p} per neighbour token, and the action is

    u^l = sum_{p in N^l} k^{l,p}(x_N^l; theta) x^p                       (eq:final_action)

Strictly distributed: a token outside the neighbour set is zeroed before the first layer,
gets -inf attention logits in every layer and has no term in the sum, so its state cannot
change the output. For stochastic actors (BenchMARL's loc/scale outputs), the mean is the gain
form and the scale comes from a separate head psi(x_N^l; alpha) (eq:stochastic_regulator).
Parameters are per BenchMARL group and do not depend on the number of agents or tokens.
"""

from __future__ import annotations

import importlib.resources
import logging
import math
from dataclasses import dataclass, MISSING
from typing import Dict, Optional, Sequence, Tuple, Type

import torch
from benchmarl.models.common import Model, ModelConfig, parse_model_config
from benchmarl.utils import _class_from_name, _read_yaml_config
from tensordict import TensorDictBase
from torch import nn, Tensor

from benchmarl_gaingain.models.activations import traced_or_transformed
from benchmarl_gaingain.models.relay import PursuitEvasionRelay
from benchmarl_gaingain.models.tokens import (
    append_extra_tokens,
    ENTITY_LAYOUTS,
    FlatLayout,
    LAYOUTS,
    NEIGHBOUR_STATES,
    PursuitEvasionLayout,
    StructuredLayout,
    Tokens,
)

_log = logging.getLogger(__name__)

YAML_PATH = importlib.resources.files("benchmarl_gaingain.conf") / "model" / "layers" / "attention_gain.yaml"


class GroupLinear(nn.Module):
    """Affine map with one weight set shared by the team, or one per agent (share_params=False)."""

    def __init__(self, n_param_sets: int, in_features: int, out_features: int, device=None):
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)  # torch.nn.Linear's default initialisation range
        self.weight = nn.Parameter(
            torch.empty(n_param_sets, in_features, out_features, device=device).uniform_(-bound, bound)
        )
        self.bias = nn.Parameter(
            torch.empty(n_param_sets, out_features, device=device).uniform_(-bound, bound)
        )

    def forward(self, x: Tensor) -> Tensor:  # x: [*batch, n_agents, n_tokens, in]
        if self.weight.shape[0] == 1:
            # one addmm: the bias rides in the matrix product instead of a pass of its own
            # (the same numbers as x @ W + b)
            return nn.functional.linear(x, self.weight[0].t(), self.bias[0])
        return torch.einsum("...ati,aio->...ato", x, self.weight) + self.bias.unsqueeze(-2)


class SelfAttentionLayer(nn.Module):
    """One layer of eq:layers: Q = A X, K = B X, V = C X,
    Y = chi(softmax(beta(Q) beta(K)^T) beta(V)) over neighbour tokens only, X' = psi(D Y).
    Q, K, V have ``width`` features (default ``out_features``); D maps them to ``out_features``."""

    def __init__(self, n_param_sets, in_features, out_features, beta, chi, psi, device=None, width=None):
        super().__init__()
        width = out_features if width is None else width
        self.query_key_value = GroupLinear(n_param_sets, in_features, 3 * width, device)
        self.output = GroupLinear(n_param_sets, width, out_features, device)
        self.beta, self.chi, self.psi = beta(), chi(), psi()

    def forward(self, x: Tensor, neighbours: Tensor) -> Tensor:
        # x: [*batch, n_agents, n_tokens, in]; neighbours: [*batch, n_agents, n_tokens] bool
        return self.transform(self.attend(self.project(x), neighbours))

    def project(self, x: Tensor) -> Tensor:
        """beta(Q), beta(K), beta(V) side by side, token by token: [..., 3 * width]."""
        return self.beta(self.query_key_value(x))

    def attend(self, projected: Tensor, neighbours: Tensor) -> Tensor:
        """softmax(Q K^T / sqrt(d)) V per agent over its tokens [..., n_tokens, 3 * width], a
        non-neighbour key masked out (logit -inf, weight exactly 0). The 1/sqrt(width) logit scale
        keeps tanh-bounded logits from saturating the softmax. Written as two batched products
        and a softmax: with 8 tokens per agent this is 15-20% faster on CPU, forward and
        backward, than torch's fused scaled_dot_product_attention, whose kernel is made for
        long sequences (results/bench/README.md). The agent's own token is always a
        neighbour, so no row is fully masked."""
        n_tokens, width = projected.shape[-2], projected.shape[-1] // 3
        query, key, value = projected.reshape(-1, n_tokens, 3 * width).chunk(3, dim=-1)
        logits = torch.bmm(query, key.transpose(-1, -2)).mul_(1.0 / math.sqrt(width))
        logits = logits.masked_fill_(~neighbours.reshape(-1, 1, n_tokens), -math.inf)
        attended = torch.bmm(logits.softmax(dim=-1), value)
        return attended.reshape(*projected.shape[:-1], width)

    def transform(self, attended: Tensor) -> Tensor:
        """psi(D chi(Y)), token by token."""
        return self.psi(self.output(self.chi(attended)))


class NeighbourRows:
    """The neighbour tokens of a batch as rows of one matrix, and back.

    A non-neighbour token's key and value are masked out in every layer and its gain has no term
    in eq:final_action, so its own row (its query and everything computed from it) can never
    reach an action: the token-by-token maps of a layer need only the neighbours' rows (often a
    half of the tokens). Attention needs each agent's tokens side by side, so the projected rows
    are put back in place for it, with zeros where non-neighbours were: masked, they get
    weight 0 exactly as before, and each row's numbers are those of the padded computation."""

    def __init__(self, neighbours: Tensor):
        self.shape = neighbours.shape  # [*batch, n_agents, n_tokens]
        self.index = neighbours.reshape(-1).nonzero().squeeze(-1)

    def pack(self, x: Tensor) -> Tensor:  # [*shape, F] -> [rows, F]
        return x.reshape(-1, x.shape[-1]).index_select(0, self.index)

    def unpack(self, rows: Tensor) -> Tensor:  # [rows, F] -> [*shape, F], zeros elsewhere
        # in place into fresh zeros: one pass fewer than index_copy's copy of them
        padded = rows.new_zeros(self.shape.numel(), rows.shape[-1]).index_copy_(0, self.index, rows)
        return padded.view(*self.shape, rows.shape[-1])


class AttentionStack(nn.Module):
    """W layers of eq:layers; the last one is linear so gains are not bounded by psi. Its
    queries, keys and values have ``last_width`` features (None: as many as its output, U X)."""

    def __init__(self, n_param_sets, sizes: Sequence[int], beta, chi, psi, device=None, last_width=None):
        super().__init__()
        last = len(sizes) - 2
        self.layers = nn.ModuleList(
            SelfAttentionLayer(
                n_param_sets, sizes[i], sizes[i + 1], beta, chi, psi if i < last else nn.Identity, device,
                width=last_width if i == last else None,
            )
            for i in range(len(sizes) - 1)
        )
        self.shared = n_param_sets == 1

    def forward(self, x: Tensor, neighbours: Tensor) -> Tensor:
        """Gains [*batch, n_agents, n_tokens, out], zero at non-neighbours (rows that nothing
        reads). With one parameter set, only the neighbours' rows are computed (NeighbourRows);
        per-agent parameter sets compute every token, and so do calls whose shapes must not
        depend on the data: graphs traced for export, and torch.func transforms (torchrl's
        losses vmap critics over parameter sets)."""
        if not self.shared or traced_or_transformed(x):
            for layer in self.layers:
                x = layer(x, neighbours)
            return x
        rows = NeighbourRows(neighbours)
        hidden = rows.pack(x)
        for layer in self.layers:
            hidden = layer.transform(rows.pack(layer.attend(rows.unpack(layer.project(hidden)), neighbours)))
        return rows.unpack(hidden)


class ScaleHead(nn.Module):
    """psi(x_N; alpha) of eq:stochastic_regulator: the exploration scale from the mean of the
    neighbour tokens' features. Its own parameters alpha; small, since it only sets the noise."""

    def __init__(self, n_param_sets, in_features, hidden, out_features, activation, device=None):
        super().__init__()
        self.hidden = GroupLinear(n_param_sets, in_features, hidden, device)
        self.activation = activation()
        self.out = GroupLinear(n_param_sets, hidden, out_features, device)

    def forward(self, features: Tensor, keep: Tensor) -> Tensor:
        # features: [*batch, n_agents, n_tokens, F] (zero outside the neighbours); keep: [..., 1]
        pooled = features.sum(dim=-2, keepdim=True) / keep.sum(dim=-2, keepdim=True)
        return self.out(self.activation(self.hidden(pooled))).squeeze(-2)


def _input_name(key) -> str:
    return key[-1] if isinstance(key, tuple) else key


class AttentionGain(Model):
    """Distributed nonlinear feedback gain from self-attention (see module docstring).

    Args:
        num_cells: widths of the hidden attention layers; W = len(num_cells) + 1 layers.
        beta_class, chi_class, psi_class: the activations beta, chi, psi of eq:layers.
        comm_radius: neighbours are tokens at distance <= comm_radius; None = every token.
            With ``relay_teammates``, the radius of the communication links instead.
        token_layout: one of ``tokens.LAYOUTS`` ("auto" picks one; see ``tokens.py``).
        position_slice: [start, stop) of the agent's position in its input (flat layout).
        zero_init_gains: initialise the last layer to zero, so that every gain starts at 0.
        gain_layer_width: features of the last layer's queries, keys and values (its A_W, B_W,
            C_W); its D_W maps them to the U X gain block. None: U X, so the last attention is as
            narrow as a gain block (1 feature in the LQR game: a bottleneck, see the yaml).
        relay_teammates: neighbours are what the agent senses plus what the teammates it
            senses within comm_radius sense (``relay.py``; the pursuit_evasion layout's
            decentralised actors); every sensed or relayed entity is a neighbour.
        learn_scale: stochastic actors learn their exploration scale with the head psi
            (eq:stochastic_regulator); false fixes it: the scale output is 0, which BenchMARL's
            scale_mapping turns into its bias (biased_softplus_0.3: a scale of 0.3 throughout,
            as the authors' navigation code fixes theirs).
    """

    def __init__(
        self,
        num_cells: Sequence[int],
        beta_class: Type[nn.Module],
        chi_class: Type[nn.Module],
        psi_class: Type[nn.Module],
        comm_radius: Optional[float],
        token_layout: str,
        position_slice: Optional[Sequence[int]],
        zero_init_gains: bool,
        relay_teammates: bool = False,
        learn_scale: bool = True,
        gain_layer_width: Optional[int] = None,
        **kwargs,
    ):
        super().__init__(**kwargs)
        self._token_layout = token_layout
        self.comm_radius = comm_radius
        self.input_names = [_input_name(k) for k in self.in_keys]
        self.layout = self._build_layout(token_layout, position_slice)
        self.extra_names = [n for n in self.input_names if n not in self.layout.input_names]
        if isinstance(self.layout, FlatLayout) and comm_radius is not None and position_slice is None:
            if self.input_has_agent_dim and not self.centralised:
                raise ValueError(
                    f"AttentionGainConfig.comm_radius={comm_radius} needs the agents' positions, "
                    "but token_layout='flat' has position_slice=None; set position_slice to the "
                    "[start, stop) indices of the position in the observation, or comm_radius=None"
                )
        _log.info("attention_gain for group %r uses token layout %r", self.agent_group, self.layout.name)
        self.relay = None
        if relay_teammates:
            decentralised = self.input_has_agent_dim and not self.centralised
            if not isinstance(self.layout, PursuitEvasionLayout) or not decentralised:
                raise ValueError(
                    "AttentionGainConfig.relay_teammates=true relays simple_tag_3v3 observations between "
                    "the agents of a decentralised model (token_layout 'pursuit_evasion'); got layout "
                    f"{self.layout.name!r}, centralised={self.centralised}, input_has_agent_dim={self.input_has_agent_dim}"
                )
            self.relay = PursuitEvasionRelay(self._input_shapes()["observation"][0], self.agent_group, self._group_sizes())

        self.output_features = self.output_leaf_spec.shape[-1]
        self.stochastic = self._outputs_loc_and_scale()
        self.action_features = self.output_features // 2 if self.stochastic else self.output_features

        probe = self._neighbour_tokens(self._zero_inputs())
        self.state_dim = probe.state.shape[-1]
        n_param_sets = 1 if self.share_params else self.n_agents
        sizes = [probe.features.shape[-1], *num_cells]
        activations = dict(beta=beta_class, chi=chi_class, psi=psi_class, device=self.device)
        self.gain_net = AttentionStack(
            n_param_sets, [*sizes, self.action_features * self.state_dim], **activations,
            last_width=gain_layer_width,
        )
        if zero_init_gains:
            # Start from k^{l,p} = 0, i.e. u = 0: random initial gains of order one can
            # destabilise the closed loop (the LQR game's first iterations cost ~500x zero control).
            last = self.gain_net.layers[-1].output
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
        self.scale_net = (
            ScaleHead(n_param_sets, sizes[0], num_cells[-1], self.action_features, psi_class, self.device)
            if self.stochastic and learn_scale
            else None
        )

    # ------------------------------------------------------------------ construction checks
    def _perform_checks(self):
        super()._perform_checks()
        for key, spec in self.input_spec.items(True, True):
            if self.input_has_agent_dim and (len(spec.shape) < 2 or spec.shape[0] != self.n_agents):
                raise ValueError(
                    f"attention_gain input {key!r} has shape {tuple(spec.shape)}; expected "
                    f"[n_agents={self.n_agents}, ...] since input_has_agent_dim=True"
                )
        names = [_input_name(k) for k in self.input_spec.keys(True, True)]
        if len(set(names)) != len(names):
            raise ValueError(f"attention_gain needs distinct input names, got keys {self.in_keys}")
        if self.output_has_agent_dim and self.output_leaf_spec.shape[-2] != self.n_agents:
            raise ValueError(
                f"attention_gain output {self.out_key!r} has shape {tuple(self.output_leaf_spec.shape)}; "
                f"expected [n_agents={self.n_agents}, features]"
            )

    def _input_shapes(self) -> Dict[str, tuple]:
        agent_dims = 1 if self.input_has_agent_dim else 0
        return {
            _input_name(k): tuple(spec.shape[agent_dims:])
            for k, spec in self.input_spec.items(True, True)
        }

    def _build_layout(self, token_layout: str, position_slice):
        shapes = self._input_shapes()
        if token_layout != "flat" and position_slice is not None:
            raise ValueError(
                f"AttentionGainConfig.position_slice={list(position_slice)} is read only by "
                f"token_layout='flat'; got token_layout={token_layout!r}"
            )
        if token_layout == "auto":
            token_layout = self._infer_layout(shapes)
        if token_layout == "structured":
            return StructuredLayout(shapes)
        if token_layout in ENTITY_LAYOUTS:
            if "observation" not in shapes or len(shapes["observation"]) != 1:
                raise ValueError(
                    f"token_layout={token_layout!r} needs a flat 'observation' input; got inputs {shapes}"
                )
            layout_class, _ = ENTITY_LAYOUTS[token_layout]
            return layout_class(shapes["observation"][0], self.agent_group, self._group_sizes())
        for name, shape in shapes.items():
            if len(shape) != 1:
                raise ValueError(
                    f"token_layout='flat' needs flat inputs [features]; input {name!r} has "
                    f"per-agent shape {shape}"
                )
        return FlatLayout({n: s[0] for n, s in shapes.items()}, position_slice)

    def _group_sizes(self) -> Dict[str, int]:
        if self.action_spec is None:
            raise ValueError(
                f"token_layout={self._token_layout!r} counts the agents of every group from the "
                "action spec, but get_model was called with action_spec=None; pass BenchMARL's "
                "action spec or use token_layout='flat'"
            )
        return {group: self.action_spec[group].shape[0] for group in self.action_spec.keys()}

    def _infer_layout(self, shapes) -> str:
        """auto: structured for our scenarios' dict observations; an entity layout when the
        groups are those it reads (simple_tag's, our 3v3's, or teams named by perimeter-defence
        roles); flat otherwise.

        The choice rests on what every group's model sees alike (the groups' names and sizes in
        the action spec), never on one group's observation size: a model sees only its own
        group's observation, so a size that happens to fit (simple_push's adversary fits
        simple_tag's layout, its agent does not) would give the teams of one task different
        layouts. A group whose observation then does not fit the chosen layout is an error that
        says which layout to name, not a silent per-group fallback."""
        if NEIGHBOUR_STATES in shapes:
            return "structured"
        if self.action_spec is None or not self.input_has_agent_dim:
            return "flat"
        for name, (layout_class, reads_groups) in ENTITY_LAYOUTS.items():
            if reads_groups(self.action_spec.keys()):
                observation = shapes.get("observation")
                try:
                    if observation is None or len(observation) != 1:
                        raise ValueError(f"it reads a flat 'observation' input; got inputs {shapes}")
                    layout_class(observation[0], self.agent_group, self._group_sizes())
                except ValueError as mismatch:
                    raise ValueError(
                        f"attention_gain token_layout='auto' picked {name!r} from the groups "
                        f"{sorted(self.action_spec.keys())}, but group {self.agent_group!r} does not "
                        f"fit it: {mismatch}. Tasks that share these group names but not this "
                        f"observation (e.g. vmas/simple_push) need token_layout='flat'"
                    ) from None
                return name
        return "flat"

    def _outputs_loc_and_scale(self) -> bool:
        """BenchMARL's stochastic continuous actors write loc and scale, concatenated, to
        (group, "logits"); a NormalParamExtractor splits them afterwards."""
        if self.is_critic or _input_name(self.out_key) != "logits" or self.action_spec is None:
            return False
        action = self.action_spec[self.agent_group, "action"]
        return action.domain == "continuous" and self.output_features == 2 * action.shape[-1]

    def _zero_inputs(self) -> Dict[str, Tensor]:
        zeros = self.input_spec.zero()
        return self._read_inputs(zeros)

    # ------------------------------------------------------------------ forward pass
    def _read_inputs(self, tensordict: TensorDictBase) -> Dict[str, Tensor]:
        inputs = {name: tensordict.get(key) for name, key in zip(self.input_names, self.in_keys)}
        if not self.input_has_agent_dim:  # a global state: one pseudo-agent holds it
            inputs = {name: x.unsqueeze(-2) for name, x in inputs.items()}
        return inputs

    def _neighbour_tokens(self, inputs: Dict[str, Tensor]) -> Tokens:
        if self.relay is not None:
            inputs = {**inputs, "observation": self.relay(inputs["observation"], self.comm_radius)}
        local = append_extra_tokens(
            self.layout.local_tokens(inputs), [inputs[n] for n in self.extra_names]
        )
        if self.centralised:
            return _pool_team_tokens(local)
        if self.layout.communicates:
            positions = self.layout.positions(inputs) if self.layout.position_slice else None
            return _teammate_tokens(local, positions)
        return own_tokens(local)

    def _forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_key, self.feedback(self._read_inputs(tensordict)))
        return tensordict

    def feedback(self, inputs: Dict[str, Tensor]) -> Tensor:
        radius = None if self.relay is not None else self.comm_radius  # the relay used it for the links
        features, state, keep = masked_neighbours(self._neighbour_tokens(inputs), radius)
        if not self.share_params and features.shape[-3] != self.n_agents:
            # One global state read by each agent's own parameter set.
            expand = lambda x: x.expand(*x.shape[:-3], self.n_agents, *x.shape[-2:])  # noqa: E731
            features, state, keep = expand(features), expand(state), expand(keep)
        action = gain_feedback(self.gain_net, features, state, keep, self.action_features)
        if self.stochastic:
            # eq:stochastic_regulator: the exploration scale psi(x_N; alpha) from its own head,
            # or 0 (the scale mapping's bias) when the scale is fixed
            scale = self.scale_net(features, keep) if self.scale_net is not None else torch.zeros_like(action)
            action = torch.cat([action, scale], dim=-1)
        if not self.output_has_agent_dim:
            action = action.mean(dim=-2)
        return action


def masked_neighbours(tokens: Tokens, comm_radius: Optional[float]) -> Tuple[Tensor, Tensor, Tensor]:
    """Token features and states zeroed outside the neighbour set, and that set as ``keep``
    [*batch, n_agents, n_tokens, 1]: the agent's own token (distance 0) is always in, padding
    slots (distance inf) never are, others when within ``comm_radius``."""
    neighbours = tokens.distance.isfinite()
    if comm_radius is not None:
        neighbours = neighbours & (tokens.distance <= comm_radius)
    keep = neighbours.unsqueeze(-1)
    return torch.where(keep, tokens.features, 0.0), torch.where(keep, tokens.state, 0.0), keep


def gain_feedback(
    gain_net: AttentionStack, features: Tensor, state: Tensor, keep: Tensor, action_features: int
) -> Tensor:
    """eq:final_action, u^l = sum_p k^{l,p} x^p over the neighbour tokens p only, from the
    outputs of ``masked_neighbours``: [*batch, n_agents, action_features]."""
    gains = gain_net(features, keep.squeeze(-1)).unflatten(-1, (action_features, state.shape[-1]))
    terms = torch.einsum("...tux,...tx->...tu", gains, state)
    return torch.where(keep, terms, 0.0).sum(dim=-2)


def own_tokens(local: Tokens) -> Tokens:
    """A decentralised agent that does not communicate reads only its own local tokens."""
    return _with_own_flag(local, local.distance.new_ones(local.distance.shape))


def _with_own_flag(tokens: Tokens, own: Tensor) -> Tokens:
    return Tokens(
        state=tokens.state,
        features=torch.cat([tokens.features, own.unsqueeze(-1).to(tokens.features.dtype)], -1),
        distance=tokens.distance,
    )


def _pool_team_tokens(local: Tokens) -> Tokens:
    """Centralised critics see every teammate's tokens, whatever the distance."""
    n_agents, n_tokens = local.state.shape[-3:-1]

    state = local.state.flatten(-3, -2).unsqueeze(-3).expand(*local.state.shape[:-3], n_agents, -1, -1)
    features = local.features.flatten(-3, -2).unsqueeze(-3).expand(
        *local.features.shape[:-3], n_agents, -1, -1
    )
    valid = torch.where(local.distance.isfinite(), 0.0, math.inf).to(local.distance.dtype)
    distance = valid.flatten(-2, -1).unsqueeze(-2).expand(*valid.shape[:-2], n_agents, -1)
    own = torch.eye(n_agents, device=state.device).repeat_interleave(n_tokens, dim=-1)
    return _with_own_flag(Tokens(state, features, distance), own.expand(distance.shape))


def _teammate_tokens(local: Tokens, positions: Optional[Tensor]) -> Tokens:
    """Flat layout: agent l's tokens are the input vectors of its teammates (itself included),
    at their distance from l (0 when positions are unknown and comm_radius is None)."""
    n_agents = local.state.shape[-3]
    share = lambda x: x.squeeze(-2).unsqueeze(-3).expand(*x.shape[:-3], n_agents, n_agents, x.shape[-1])  # noqa: E731
    if positions is None:
        distance = local.distance.new_zeros(*local.distance.shape[:-2], n_agents, n_agents)
    else:
        distance = torch.linalg.vector_norm(positions.unsqueeze(-2) - positions.unsqueeze(-3), dim=-1)
    own = torch.eye(n_agents, device=distance.device).expand(distance.shape)
    return _with_own_flag(Tokens(share(local.state), share(local.features), distance), own)


@dataclass
class AttentionGainConfig(ModelConfig):
    """Config of :class:`AttentionGain`; fields mirror ``conf/model/layers/attention_gain.yaml``."""

    num_cells: Sequence[int] = MISSING
    beta_class: Type[nn.Module] = MISSING
    chi_class: Type[nn.Module] = MISSING
    psi_class: Type[nn.Module] = MISSING
    comm_radius: Optional[float] = None
    token_layout: str = "auto"
    position_slice: Optional[Sequence[int]] = None
    zero_init_gains: bool = True
    relay_teammates: bool = False
    learn_scale: bool = True
    # Policy files pickled before the field existed read this class default: keep it None (their
    # last layer is U X wide).
    gain_layer_width: Optional[int] = None

    def __post_init__(self):
        """Checks every field's type and value, as hydra and Python users can set any of them;
        errors name the field, the value and what was expected."""
        cells = list(self.num_cells) if isinstance(self.num_cells, Sequence) and not isinstance(self.num_cells, str) else None
        if not cells or any(not _is_int(c) or c <= 0 for c in cells):
            raise ValueError(
                f"AttentionGainConfig.num_cells={self.num_cells!r}: expected a non-empty list of "
                "positive ints, e.g. [64, 64]"
            )
        for field in ACTIVATION_FIELDS:
            _check_activation(field, getattr(self, field))
        if self.comm_radius is not None and not (_is_real(self.comm_radius) and self.comm_radius >= 0):
            raise ValueError(
                f"AttentionGainConfig.comm_radius={self.comm_radius!r}: expected a distance >= 0 "
                "or None (every token a neighbour)"
            )
        if self.token_layout not in LAYOUTS:
            raise ValueError(
                f"AttentionGainConfig.token_layout={self.token_layout!r}: expected one of {LAYOUTS}"
            )
        if self.position_slice is not None:
            bounds = list(self.position_slice) if isinstance(self.position_slice, Sequence) else []
            if len(bounds) != 2 or not all(map(_is_int, bounds)) or not 0 <= bounds[0] < bounds[1]:
                raise ValueError(
                    f"AttentionGainConfig.position_slice={self.position_slice!r}: expected "
                    "[start, stop) ints with 0 <= start < stop"
                )
        if self.gain_layer_width is not None and not (_is_int(self.gain_layer_width) and self.gain_layer_width > 0):
            raise ValueError(
                f"AttentionGainConfig.gain_layer_width={self.gain_layer_width!r}: expected a positive "
                "int or None (as many features as the gain block, U X)"
            )
        for field in ("zero_init_gains", "relay_teammates", "learn_scale"):
            if not isinstance(getattr(self, field), bool):
                raise ValueError(f"AttentionGainConfig.{field}={getattr(self, field)!r}: expected true or false")

    @staticmethod
    def associated_class():
        return AttentionGain

    @classmethod
    def get_from_yaml(cls, path: Optional[str] = None) -> "AttentionGainConfig":
        """Loads the config from ``path``, by default this package's attention_gain.yaml."""
        path = str(path or YAML_PATH)
        config = _read_yaml_config(path)
        for field in ACTIVATION_FIELDS:
            try:
                _class_from_name(config[field])
            except (ImportError, AttributeError, ValueError, KeyError) as error:
                raise ValueError(
                    f"{path}: {field}={config.get(field)!r} does not name an importable class "
                    f"(e.g. torch.nn.Tanh): {error}"
                ) from None
        return cls(**parse_model_config(config))


ACTIVATION_FIELDS = ("beta_class", "chi_class", "psi_class")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_activation(field: str, activation) -> None:
    """An activation field holds a torch.nn.Module class that builds with no arguments."""
    if not (isinstance(activation, type) and issubclass(activation, nn.Module)):
        raise ValueError(
            f"AttentionGainConfig.{field}={activation!r}: expected a torch.nn.Module class such "
            "as torch.nn.Tanh (in yaml or on the command line, its dotted name)"
        )
    try:
        activation()
    except TypeError as error:
        raise ValueError(
            f"AttentionGainConfig.{field}={activation.__module__}.{activation.__name__} cannot be "
            f"built without arguments, as an activation must: {error}"
        ) from None
