"""Where one MAPPO minibatch step of the attention gain actor goes, against the MLP actor and the
FLOP floor of this core.

    OMP_NUM_THREADS=1 python bench/profile_attention_gain.py [--minibatch 400] [--steps 30] [--threads 1] [--name NAME]

One step is what MAPPO does per minibatch for the actor: the forward pass on a minibatch of
frames of gaingain/simple_tag_3v3's pursuer group (3 agents, real observations from the task's
own spec), a backward pass of a scalar loss of the actions, and an Adam step. The script prints

- the stages of ours' forward pass (token building, masking, the attention layers, the gain
  contraction of eq:final_action, the scale head), backward and the optimizer, in ms per step;
- the FLOPs of one step (torch.utils.flop_counter) and the GFLOP/s it achieves, against a
  1024 x 1024 matmul on the same thread: the floor a step of that many FLOPs could reach;
- the same step for the sweep's MLP [256, 256, 256] actor (conf/model/layers/mlp_3x256.yaml);
- the fraction of tokens that are neighbours (only their rows are computed, NeighbourRows).

It writes results/bench/<name>.json and .csv (command, versions, numbers; the name defaults to
profile_attention_gain_<threads>threads); an existing file is kept unless --overwrite.
"""

from __future__ import annotations

import argparse
import importlib.resources
import sys
import time
from pathlib import Path
from typing import Callable, Dict

import pandas as pd
import torch
from benchmarl.models import MlpConfig
from tensordict import TensorDict
from torch.utils.flop_counter import FlopCounterMode

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.attention_gain import gain_feedback, masked_neighbours
from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, write_json
from benchmarl_gaingain.tasks.simple_tag_3v3 import SimpleTag3v3Task
from benchmarl_gaingain.versions import package_versions

GROUP = "pursuer"
LAYERS = importlib.resources.files("benchmarl_gaingain.conf") / "model" / "layers"
OUT = Path("results/bench")


def group_specs():
    """The pursuer group's observation, actor output (loc and scale) and the task's action
    spec, and the environment they come from."""
    from torchrl.data import Composite, Unbounded

    task = SimpleTag3v3Task.SIMPLE_TAG_3V3.get_from_yaml()
    env = task.get_env_fun(num_envs=10, continuous_actions=True, seed=0, device="cpu")()
    observation = task.observation_spec(env)[GROUP]
    action_spec = task.action_spec(env)
    n_agents, n_actions = action_spec[GROUP, "action"].shape
    output = Composite(
        {GROUP: Composite({"logits": Unbounded(shape=(n_agents, 2 * n_actions))}, shape=(n_agents,))}
    )
    return Composite({GROUP: observation}), output, action_spec, n_agents, env


def build(config, specs):
    input_spec, output_spec, action_spec, n_agents, _ = specs
    return config.get_model(
        input_spec=input_spec, output_spec=output_spec, agent_group=GROUP, input_has_agent_dim=True,
        n_agents=n_agents, centralised=False, share_params=True, device="cpu", action_spec=action_spec,
    )


def minibatch(specs, frames: int):
    """``frames`` observations of the pursuers from games played with random actions (10
    environments side by side), so that who sees whom within 1 m is as in play."""
    env = specs[-1]
    torch.manual_seed(0)
    played = env.rollout(-(-frames // env.batch_size.numel()))  # random actions
    observation = played.get((GROUP, "observation")).flatten(0, 1)[:frames]
    return TensorDict({GROUP: TensorDict({"observation": observation}, batch_size=observation.shape[:2])}, batch_size=[frames])


def step_function(model, batch) -> Callable[[], None]:
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)

    def step():
        optimizer.zero_grad()
        out = model(batch.clone(False))
        out.get((GROUP, "logits")).square().mean().backward()
        optimizer.step()

    return step


def ms_per_call(function: Callable[[], None], steps: int) -> float:
    function()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        function()
    return 1e3 * (time.perf_counter() - start) / steps


def forward_stages(model, batch) -> Dict[str, Callable[[], object]]:
    """Ours' forward pass cut into its stages, each from the previous one's outputs (grad on)."""
    inputs = model._read_inputs(batch)
    tokens = model._neighbour_tokens(inputs)
    features, state, keep = masked_neighbours(tokens, model.comm_radius)
    return {
        "tokens from the observation": lambda: model._neighbour_tokens(inputs),
        "neighbour mask": lambda: masked_neighbours(tokens, model.comm_radius),
        "attention layers": lambda: model.gain_net(features, keep.squeeze(-1)),
        "gain contraction (eq:final_action)": lambda: gain_feedback(
            model.gain_net, features, state, keep, model.action_features
        ),
        "scale head": lambda: model.scale_net(features, keep),
    }


class _WholeProgram:
    """Stands in for FlopCounterMode's module tracker, which cannot walk TensorDict modules:
    every FLOP is counted once, under "Global"."""

    parents = {"Global"}

    def __enter__(self):
        return self

    def __exit__(self, *args):
        return None


def step_flops(step: Callable[[], None]) -> int:
    counter = FlopCounterMode(display=False)
    counter.mod_tracker = _WholeProgram()
    with counter:
        step()
    return counter.get_total_flops()


def matmul_gflops(size: int = 1024, repeats: int = 10) -> float:
    """The rate of one large matrix product on the same threads: what a step of that many FLOPs
    could reach at best."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    seconds = ms_per_call(lambda: a @ b, repeats) / 1e3
    return 2 * size**3 / seconds / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minibatch", type=int, default=400, help="frames per minibatch (MAPPO default: 6000 / 15)")
    parser.add_argument("--steps", type=int, default=30, help="timed steps per measurement")
    parser.add_argument("--threads", type=int_at_least(1), default=1, help="torch threads")
    parser.add_argument("--name", default=None, help="output file name under results/bench/ (default from the threads)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier profile of the same name")
    args = parser.parse_args()
    name = args.name or f"profile_attention_gain_{args.threads}threads"
    claim_output_dir(OUT, args.overwrite, [f"{name}.json", f"{name}.csv"])
    torch.set_num_threads(args.threads)

    specs = group_specs()
    batch = minibatch(specs, args.minibatch)
    ours = build(AttentionGainConfig.get_from_yaml(), specs)
    mlp = build(MlpConfig.get_from_yaml(str(LAYERS / "mlp_3x256.yaml")), specs)
    floor = matmul_gflops()

    rows = []
    for model_name, model in (("attention_gain", ours), ("mlp", mlp)):
        step = step_function(model, batch)
        with torch.no_grad():
            forward_ms = ms_per_call(lambda: model(batch.clone(False)), args.steps)
        step_ms = ms_per_call(step, args.steps)
        flops = step_flops(step)
        rows.append({"model": model_name, "stage": "forward (no grad)", "ms": forward_ms})
        rows.append({"model": model_name, "stage": "whole step (forward, backward, Adam)", "ms": step_ms})
        rows.append({"model": model_name, "stage": "GFLOP per step", "ms": flops / 1e9})
        rows.append({"model": model_name, "stage": "achieved GFLOP/s", "ms": flops / step_ms / 1e6})
        rows.append({"model": model_name, "stage": "FLOP floor at the matmul rate (ms)", "ms": flops / floor / 1e6})
        rows.append({"model": model_name, "stage": "parameters", "ms": sum(p.numel() for p in model.parameters())})
    inputs = ours._read_inputs(batch)
    neighbours = masked_neighbours(ours._neighbour_tokens(inputs), ours.comm_radius)[2]
    rows.append({"model": "attention_gain", "stage": "neighbour tokens (fraction)", "ms": neighbours.float().mean().item()})
    for stage, function in forward_stages(ours, batch).items():
        rows.append({"model": "attention_gain", "stage": f"forward: {stage}", "ms": ms_per_call(function, args.steps)})
    rows.append({"model": "matmul 1024", "stage": "achieved GFLOP/s", "ms": floor})
    table = pd.DataFrame(rows).rename(columns={"ms": "value (ms unless named)"})
    print(table.to_string(index=False))

    with atomic_path(OUT / f"{name}.csv") as temporary:
        table.to_csv(temporary, index=False)
    write_json(
        OUT / f"{name}.json",
        {
            "command": " ".join(["python", *sys.argv]),
            "minibatch_frames": args.minibatch,
            "timed_steps": args.steps,
            "threads": torch.get_num_threads(),
            "rows": rows,
            "versions": package_versions(),
        },
    )


if __name__ == "__main__":
    main()
