"""One robot's share of a trained ``attention_gain`` team policy, as a standalone module.

    python -m benchmarl_gaingain.agent_export policies/mappo/attention_gain/pursuer.pt \
        --out exported/pursuer [--agent 0] [--max-neighbours M]

writes ``exported/pursuer.pt`` (TorchScript, ``torch.jit.load``), ``exported/pursuer.onnx``
(ONNX with a dynamic neighbour axis, for onnxruntime) and ``exported/pursuer.json`` (inputs,
shapes, meaning, action bounds, source, command and package versions). The three are written to
temporaries and renamed together, so an interrupted export leaves none of them; existing ones
are replaced only with ``--overwrite``.

The module holds ONE agent's parameter set (``--agent`` picks it when the team was trained
with ``share_params=False``) and reads only what that robot has:

- ``own_state`` [X_own], ``neighbour_states`` [M, X_n] and ``neighbour_mask`` [M] (1/True =
  a neighbour, 0/False = ignore this row), for any M from 0 up to ``max_neighbours`` (fixed
  at export, by default the number of neighbour slots of the training game; the policy is
  defined for every M, the bound is what the export is checked for);
- it returns BenchMARL's deterministic action: the attention gain's feedback
  u = sum_p k^p(x_N) x^p (eq:final_action) is the loc of the MAPPO actor's TanhNormal, whose
  deterministic sample is tanh(loc), clamped to +-(1 - 1e-6) as torchrl's SafeTanhTransform
  does, mapped affinely onto the action bounds.

What the inputs mean, per token layout of ``models/tokens.py``:

- ``structured`` (our navigation scenario): exactly the scenario's observation of the robot,
  ``own_state`` [X], ``neighbour_states`` [M, X] (one row per other robot, relative to this
  one), ``neighbour_mask`` [M] (1 inside the communication radius).
- ``pursuit_evasion`` (the 3v3 Simple Tag game): ``own_state`` [4 + 2 O] is the start of the
  game's observation, [own velocity, own position, each obstacle's centre minus own position];
  ``neighbour_states`` [M, 5] is one other agent's block [position minus own position,
  velocity (0 0 for a pursuer, as the game observes), 1 if it is a teammate else 0] and
  ``neighbour_mask`` [M] its visibility flag. The game's own block carries the visibility flag
  in 5th place; here the 5th entry is the team, which the game encodes by the block's slot
  (pursuers first), so neighbours can come in any number and order.

Other layouts (``simple_tag``, ``flat``, communicating teammates) are refused with the layout
named. Input checks (shapes, M <= max_neighbours) run in eager mode and in the TorchScript
file; the ONNX graph checks the state widths itself (onnxruntime refuses other widths), and
``OnnxAgentPolicy`` adds the M check in front of onnxruntime.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import warnings
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn, Tensor

from benchmarl_gaingain.models.attention_gain import (
    AttentionGain,
    AttentionStack,
    gain_feedback,
    GroupLinear,
    masked_neighbours,
    own_tokens,
)
from benchmarl_gaingain.models.tokens import (
    entity_tokens,
    EntityLayout,
    NEIGHBOUR_MASK,
    NEIGHBOUR_STATES,
    OWN_STATE,
    PursuitEvasionLayout,
    StructuredLayout,
    Tokens,
)
from benchmarl_gaingain.output_files import atomic_path, atomic_paths, claim_output_dir, int_at_least, write_json
from benchmarl_gaingain.policy_io import attention_gain_actor, load_group_policy
from benchmarl_gaingain.transfer.numpy_policy import TANH_LIMIT
from benchmarl_gaingain.versions import package_versions

INPUT_NAMES = (OWN_STATE, NEIGHBOUR_STATES, NEIGHBOUR_MASK)
OUTPUT_NAME = "action"
METADATA_KEY = "benchmarl_gaingain.agent_inputs"  # the input spec, as JSON, inside both exported files


def check_agent_inputs(
    own_shape: List[int],
    neighbour_shape: List[int],
    mask_shape: List[int],
    own_width: int,
    neighbour_width: int,
    max_neighbours: int,
) -> None:
    """Raises ValueError naming the input, its shape and the expected one (TorchScript-able)."""
    if own_shape != [own_width]:
        raise ValueError(f"own_state has shape {own_shape}; expected [{own_width}]")
    if len(neighbour_shape) != 2 or neighbour_shape[1] != neighbour_width:
        raise ValueError(f"neighbour_states has shape {neighbour_shape}; expected [M, {neighbour_width}]")
    if neighbour_shape[0] > max_neighbours:
        raise ValueError(
            f"neighbour_states has M = {neighbour_shape[0]} rows; expected at most "
            f"max_neighbours = {max_neighbours}"
        )
    if mask_shape != [neighbour_shape[0]]:
        raise ValueError(f"neighbour_mask has shape {mask_shape}; expected [M] = [{neighbour_shape[0]}]")


# ---------------------------------------------------------------------------- per-agent tokens
class StructuredAgentTokens(nn.Module):
    """``structured``: the robot's inputs are the layout's own inputs, for one agent."""

    def __init__(self, model: AttentionGain):
        super().__init__()
        self.layout: StructuredLayout = model.layout
        self.own_width = self.neighbour_width = self.layout.state_dim
        self.game_neighbours = model.input_spec[model.in_keys[model.input_names.index(NEIGHBOUR_MASK)]].shape[-1]

    def forward(self, own: Tensor, neighbours: Tensor, mask: Tensor) -> Tokens:
        inputs = {OWN_STATE: own, NEIGHBOUR_STATES: neighbours, NEIGHBOUR_MASK: mask}
        return self.layout.local_tokens({name: x.unsqueeze(0) for name, x in inputs.items()})

    def from_observation(self, observation: Dict[str, Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
        """The game's observation [..., inputs] -> (own_state, neighbour_states, neighbour_mask)."""
        return tuple(observation[name] for name in INPUT_NAMES)


class EntityAgentTokens(nn.Module):
    """``pursuit_evasion``: the self and obstacle tokens are gathered from ``own_state`` by the
    layout's own gather rows; each neighbour row is one other-agent token, typed by its team."""

    def __init__(self, model: AttentionGain):
        super().__init__()
        layout: EntityLayout = model.layout
        self.game_layout = layout
        obs_size = model.input_spec[model.in_keys[0]].shape[-1]
        rows = layout.gather_index.view(layout.n_tokens, layout.ENTITY_DIM)
        teammate, opponent = (layout.TYPES.index(name) for name in ("teammate", "opponent"))
        agent_tokens = layout.type_codes[:, [teammate, opponent]].sum(-1) > 0
        self.n_own_tokens = int((~agent_tokens).sum())
        if agent_tokens[: self.n_own_tokens].any():
            raise ValueError(f"token layout {layout.name!r}: expected the other agents' tokens last")
        own_rows = rows[: self.n_own_tokens]
        self.own_width = int(own_rows[own_rows < obs_size].max()) + 1  # [own vel, own pos, obstacles]
        # The layout reads a padded 0 at index obs_size; here it sits right after own_state.
        self.register_buffer("own_rows", torch.where(own_rows == obs_size, self.own_width, own_rows).flatten())
        self.register_buffer("own_types", layout.type_codes[: self.n_own_tokens].clone())
        self.register_buffer("own_is_self", layout.is_self[: self.n_own_tokens].clone())
        codes = torch.eye(len(layout.TYPES), dtype=layout.type_codes.dtype)
        self.register_buffer("teammate_code", codes[teammate])
        self.register_buffer("opponent_code", codes[opponent])
        self.entity_dim = layout.ENTITY_DIM
        self.neighbour_width = self.entity_dim + 1  # + team
        self.game_neighbours = layout.n_tokens - self.n_own_tokens
        self.game_teammates = layout.type_codes[self.n_own_tokens :, teammate]

    def forward(self, own: Tensor, neighbours: Tensor, mask: Tensor) -> Tokens:
        own_tokens_state = torch.nn.functional.pad(own, (0, 1))[self.own_rows].unflatten(
            -1, (self.n_own_tokens, self.entity_dim)
        )
        state = torch.cat([own_tokens_state, neighbours[:, : self.entity_dim]], dim=0)
        teammate = neighbours[:, self.entity_dim :] > 0.5
        types = torch.cat([self.own_types, torch.where(teammate, self.teammate_code, self.opponent_code)], 0)
        visible = torch.cat([torch.ones_like(self.own_is_self), mask.to(own.dtype) > 0.5])
        is_self = torch.cat([self.own_is_self, torch.zeros_like(visible[self.n_own_tokens :])])
        return entity_tokens(state.unsqueeze(0), visible.unsqueeze(0), types, is_self)

    def from_observation(self, observation: Dict[str, Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
        """The game's observation [..., obs] -> (own_state, neighbour_states, neighbour_mask),
        the other agents in the game's slot order."""
        obs = observation["observation"]
        others = self.game_layout.local_tokens(observation)  # the game's tokens; other agents last
        state = others.state[..., self.n_own_tokens :, :]
        team = self.game_teammates.to(obs).expand(*state.shape[:-1]).unsqueeze(-1)
        visible = others.distance[..., self.n_own_tokens :].isfinite().to(obs.dtype)
        return obs[..., : self.own_width], torch.cat([state, team], -1), visible


AGENT_TOKENS = {StructuredLayout.name: StructuredAgentTokens, PursuitEvasionLayout.name: EntityAgentTokens}

INPUT_MEANING = {
    StructuredLayout.name: {
        OWN_STATE: "the scenario's own_state of this robot",
        NEIGHBOUR_STATES: "one row per other robot, the scenario's neighbour_states row (relative to this robot)",
        NEIGHBOUR_MASK: "1/True where that robot is a neighbour (the scenario's neighbour_mask), "
        "0/False to ignore the row",
    },
    PursuitEvasionLayout.name: {
        OWN_STATE: "[own velocity (2), own position (2), each obstacle's centre minus own position (2 each)]",
        NEIGHBOUR_STATES: "per other agent [its position minus own position (2), its velocity "
        "(2; 0 0 for a pursuer), 1 if a teammate else 0]",
        NEIGHBOUR_MASK: "1/True where that agent is visible (the game's visibility flag), "
        "0/False to ignore the row",
    },
}


def one_parameter_set(gain_net: AttentionStack, agent: int) -> AttentionStack:
    """A copy of ``gain_net`` holding only ``agent``'s parameters (the team's, if shared)."""
    single = copy.deepcopy(gain_net)
    for linear in single.modules():
        if isinstance(linear, GroupLinear) and linear.weight.shape[0] > 1:
            linear.weight = nn.Parameter(linear.weight.detach()[agent : agent + 1].clone())
            linear.bias = nn.Parameter(linear.bias.detach()[agent : agent + 1].clone())
    return single


# ---------------------------------------------------------------------------- the policy
def check_agent_index(model: AttentionGain, agent: int) -> None:
    if not 0 <= agent < model.n_agents:
        raise ValueError(
            f"agent={agent}: expected an agent index in [0, {model.n_agents}) of group {model.agent_group!r}"
        )


class AgentPolicy(nn.Module):
    """One agent's deterministic action from its own inputs, without input checks (the part
    that TorchScript traces and ONNX exports); ``CheckedAgentPolicy`` adds them."""

    def __init__(self, model: AttentionGain, agent: int, action_low: Tensor, action_high: Tensor):
        super().__init__()
        check_agent_index(model, agent)
        supported = not model.centralised and not model.extra_names and model.stochastic and model.relay is None
        if model.layout.name not in AGENT_TOKENS or not supported:
            raise ValueError(
                f"per-agent export covers decentralised stochastic actors without relay, with token layout in "
                f"{sorted(AGENT_TOKENS)}; got layout {model.layout.name!r}, centralised={model.centralised}, "
                f"extra inputs {model.extra_names}, stochastic={model.stochastic}, "
                f"relay_teammates={model.relay is not None}"
            )
        self.layout = model.layout.name
        self.tokens = AGENT_TOKENS[self.layout](model)
        self.gain_net = one_parameter_set(model.gain_net, agent)
        self.comm_radius = model.comm_radius
        self.action_features = model.action_features
        self.register_buffer("action_mid", ((action_high + action_low) / 2).detach().clone())
        self.register_buffer("action_half", ((action_high - action_low) / 2).detach().clone())

    def loc(self, own: Tensor, neighbours: Tensor, mask: Tensor) -> Tensor:
        """eq:final_action for this agent: the loc of BenchMARL's TanhNormal, [U]."""
        tokens = own_tokens(self.tokens(own, neighbours, mask))
        features, state, keep = masked_neighbours(tokens, self.comm_radius)
        return gain_feedback(self.gain_net, features, state, keep, self.action_features).squeeze(0)

    def forward(self, own: Tensor, neighbours: Tensor, mask: Tensor) -> Tensor:
        # TanhNormal's deterministic sample (torchrl skips the affine map for bounds +-1; with
        # mid 0 and half 1 it is exact anyway).
        squashed = torch.tanh(self.loc(own, neighbours, mask)).clamp(-TANH_LIMIT, TANH_LIMIT)
        return self.action_mid + self.action_half * squashed


class CheckedAgentPolicy(nn.Module):
    """``policy`` (an ``AgentPolicy`` or its traced TorchScript) behind the input checks."""

    def __init__(self, policy: nn.Module, own_width: int, neighbour_width: int, max_neighbours: int):
        super().__init__()
        if max_neighbours < 1:
            raise ValueError(f"max_neighbours={max_neighbours}: expected at least 1")
        self.policy = policy
        self.own_width, self.neighbour_width, self.max_neighbours = own_width, neighbour_width, max_neighbours

    def forward(self, own_state: Tensor, neighbour_states: Tensor, neighbour_mask: Tensor) -> Tensor:
        check_agent_inputs(
            list(own_state.shape),
            list(neighbour_states.shape),
            list(neighbour_mask.shape),
            self.own_width,
            self.neighbour_width,
            self.max_neighbours,
        )
        return self.policy(own_state, neighbour_states, neighbour_mask)


def agent_policy(
    actor: TensorDictModuleBase, agent: int = 0, max_neighbours: Optional[int] = None, name: str = "policy"
) -> CheckedAgentPolicy:
    """The per-agent policy of agent ``agent`` of a BenchMARL actor (an attention_gain network
    and BenchMARL's TanhNormal head, as MAPPO builds it)."""
    model, head = attention_gain_actor(actor, name)
    check_agent_index(model, agent)  # before it indexes the bounds
    low, high = (head.distribution_kwargs[k].expand(model.n_agents, -1) for k in ("low", "high"))
    policy = AgentPolicy(model, agent, low[agent], high[agent]).eval().requires_grad_(False)
    tokens = policy.tokens
    max_neighbours = tokens.game_neighbours if max_neighbours is None else max_neighbours
    return CheckedAgentPolicy(policy, tokens.own_width, tokens.neighbour_width, max_neighbours)


def example_inputs(policy: CheckedAgentPolicy, n_neighbours: int, generator=None) -> Tuple[Tensor, Tensor, Tensor]:
    """Random inputs with ``n_neighbours`` rows, about half of them neighbours."""
    own = torch.randn(policy.own_width, generator=generator)
    neighbours = torch.randn(n_neighbours, policy.neighbour_width, generator=generator)
    mask = (torch.rand(n_neighbours, generator=generator) < 0.5).float()
    return own, neighbours, mask


def input_spec(policy: CheckedAgentPolicy) -> dict:
    meaning = INPUT_MEANING[policy.policy.layout]
    shapes = {
        OWN_STATE: [policy.own_width],
        NEIGHBOUR_STATES: ["M", policy.neighbour_width],
        NEIGHBOUR_MASK: ["M"],
    }
    return {
        "layout": policy.policy.layout,
        "max_neighbours": policy.max_neighbours,
        "inputs": [
            {"name": name, "shape": shapes[name], "dtype": "float32", "meaning": meaning[name]}
            for name in INPUT_NAMES
        ],
        "output": {
            "name": OUTPUT_NAME,
            "shape": [policy.policy.action_features],
            "meaning": "BenchMARL's deterministic action: mid + half * clamp(tanh(loc), +-(1 - 1e-6))",
            "low": (policy.policy.action_mid - policy.policy.action_half).tolist(),
            "high": (policy.policy.action_mid + policy.policy.action_half).tolist(),
        },
        "M": f"number of neighbour rows, 0 <= M <= {policy.max_neighbours}",
    }


# ---------------------------------------------------------------------------- exporters
def to_torchscript(policy: CheckedAgentPolicy, path: Path) -> torch.jit.ScriptModule:
    """Traces the policy (every shape op follows M) and scripts the input checks around it."""
    with torch.no_grad(), warnings.catch_warnings():
        # GroupLinear branches on its parameter count, a constant of the export: not a trace hazard.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(policy.policy, example_inputs(policy, policy.max_neighbours), check_trace=False)
    scripted = torch.jit.script(
        CheckedAgentPolicy(traced, policy.own_width, policy.neighbour_width, policy.max_neighbours)
    )
    with atomic_path(path) as temporary:
        torch.jit.save(scripted, str(temporary), _extra_files={METADATA_KEY: json.dumps(input_spec(policy))})
    return scripted


def to_onnx(policy: CheckedAgentPolicy, path: Path) -> None:
    """torch.onnx.export (the torch.export-based exporter) with a dynamic M axis, 0..max_neighbours."""
    # torch.export traces at M >= 2 (it would specialise the sizes 0 and 1), so the axis spans
    # at least 0..2; M <= max_neighbours is checked by OnnxAgentPolicy (the spec in the file).
    n_traced = max(policy.max_neighbours, 2)
    n_rows = torch.export.Dim("M", min=0, max=n_traced)
    example = example_inputs(policy, n_traced)
    with warnings.catch_warnings():
        # Both neighbour inputs share the one axis M on purpose; the exporter says so.
        warnings.filterwarnings("ignore", message=".*shares the same shape constraints with another axis")
        program = torch.onnx.export(
            policy.policy,
            example,
            input_names=list(INPUT_NAMES),
            output_names=[OUTPUT_NAME],
            dynamic_shapes=(None, {0: n_rows}, {0: n_rows}),
            dynamo=True,
            external_data=False,
            verbose=False,
        )
    program.model.metadata_props[METADATA_KEY] = json.dumps(input_spec(policy))
    with atomic_path(path) as temporary:
        program.save(str(temporary), external_data=False)


class OnnxAgentPolicy:
    """An exported ``.onnx`` on onnxruntime, with the input checks of the TorchScript file."""

    def __init__(self, path: Path):
        import onnxruntime

        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.spec = json.loads(self.session.get_modelmeta().custom_metadata_map[METADATA_KEY])
        widths = {item["name"]: item["shape"][-1] for item in self.spec["inputs"]}
        self.own_width, self.neighbour_width = widths[OWN_STATE], widths[NEIGHBOUR_STATES]
        self.max_neighbours = self.spec["max_neighbours"]

    def __call__(self, own_state, neighbour_states, neighbour_mask) -> np.ndarray:
        inputs = [np.asarray(x, dtype=np.float32) for x in (own_state, neighbour_states, neighbour_mask)]
        shapes = [list(x.shape) for x in inputs]
        check_agent_inputs(*shapes, self.own_width, self.neighbour_width, self.max_neighbours)
        return self.session.run([OUTPUT_NAME], dict(zip(INPUT_NAMES, inputs)))[0]


def export_agent(
    policy_file: Path,
    out: Path,
    agent: int = 0,
    max_neighbours: Optional[int] = None,
    command: Optional[str] = None,
    overwrite: bool = False,
) -> Dict[str, Path]:
    """Writes ``<out>.pt``, ``<out>.onnx`` and ``<out>.json`` for one agent of a policy file, all
    three or none; existing ones are an :class:`OutputExistsError` unless ``overwrite``."""
    loaded = load_group_policy(policy_file)
    if loaded.model_name != "attention_gain":
        raise ValueError(f"{policy_file} holds a {loaded.model_name!r} policy; expected 'attention_gain'")
    policy = agent_policy(loaded.policy, agent, max_neighbours, str(policy_file))
    paths = {kind: out.with_name(out.name + f".{kind}") for kind in ("pt", "onnx", "json")}
    claim_output_dir(out.parent, overwrite, names=[path.name for path in paths.values()])
    summary = {
        **input_spec(policy),
        "source": str(policy_file),
        "group": loaded.group,
        "task": loaded.task_name,
        "frames": loaded.frames,
        "agent": agent,
        "files": {"torchscript": paths["pt"].name, "onnx": paths["onnx"].name},
        "command": command,
        "versions": package_versions(),
    }
    with atomic_paths(paths.values()) as (torchscript, onnx, json_file):
        to_torchscript(policy, torchscript)
        to_onnx(policy, onnx)
        write_json(json_file, summary)
    return paths


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy_file", type=Path, help="attention_gain policy file, policies/<algo>/<arch>/<group>.pt")
    parser.add_argument("--out", type=Path, required=True, help="output path without suffix, e.g. exported/pursuer")
    parser.add_argument(
        "--agent", type=int_at_least(0), default=0, help="whose parameters to export (share_params=False)"
    )
    parser.add_argument(
        "--max-neighbours", type=int_at_least(1), default=None, help="largest M (default: the game's slots)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace existing <out>.pt/.onnx/.json")
    args = parser.parse_args(argv)
    arguments = argv if argv is not None else sys.argv[1:]
    command = " ".join(["python -m benchmarl_gaingain.agent_export", *arguments])
    exported = export_agent(args.policy_file, args.out, args.agent, args.max_neighbours, command, args.overwrite)
    for kind, path in exported.items():
        print(f"{kind}: {path}")


if __name__ == "__main__":
    main()
