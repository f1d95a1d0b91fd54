"""Per-agent export: the TorchScript file and the ONNX file (on onnxruntime) give one agent's
BenchMARL deterministic action from that agent's own inputs, for any number of neighbours up
to the export's maximum; masked neighbours do not matter; wrong inputs are refused by name."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain import agent_export
from benchmarl_gaingain.agent_export import (
    agent_policy,
    AgentPolicy,
    example_inputs,
    main,
    METADATA_KEY,
    OnnxAgentPolicy,
    to_onnx,
    to_torchscript,
)
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.output_files import OutputExistsError
from benchmarl_gaingain.policy_io import load_group_policy
from gain_specs import simple_tag_model
from test_plugin import tiny_experiment_config

REPO = Path(__file__).resolve().parents[1]
GAMES = {  # layout: (committed policy file, task, group, task overrides of the untrained policy)
    "pursuit_evasion": ("policies/mappo/attention_gain/pursuer.pt", "gaingain/simple_tag_3v3", "pursuer", {}),
    "structured": ("policies/navigation/grid/robots.pt", "gaingain/unicycle_navigation", "robots", {"n_agents": 4}),
}
TOLERANCE = 1e-5
BATCH = 12


def untrained_actor(tmp_path, task_name, group, overrides):
    """A fresh MAPPO actor with one parameter set per agent and non-zero initial gains."""
    task = task_config_registry[task_name].get_from_yaml()
    task.config.update({"max_steps": 5, **overrides})
    model = AttentionGainConfig.get_from_yaml()
    model.zero_init_gains = False
    config = tiny_experiment_config(tmp_path)
    config.share_policy_params = False
    experiment = Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model,
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=3,
        config=config,
    )
    return experiment.group_policies[group]


@pytest.fixture(
    scope="module",
    params=[(layout, kind) for layout in GAMES for kind in ("trained", "untrained")],
    ids=lambda p: "-".join(p),
)
def exported(request, tmp_path_factory):
    """(BenchMARL actor, its model, agent, eager per-agent policy, TorchScript, ONNX runner)."""
    layout, kind = request.param
    policy_file, task_name, group, overrides = GAMES[layout]
    out = tmp_path_factory.mktemp(f"{layout}-{kind}")
    if kind == "trained":  # through the CLI, with the committed file
        actor = load_group_policy(REPO / policy_file).policy
        agent = 1
        main([str(REPO / policy_file), "--out", str(out / group), "--agent", str(agent)])
        policy = agent_policy(actor, agent)
    else:
        actor = untrained_actor(out, task_name, group, overrides)
        model = next(m for m in actor.modules() if isinstance(m, AttentionGain))
        agent = model.n_agents - 1
        policy = agent_policy(actor, agent)
        to_torchscript(policy, out / f"{group}.pt")
        to_onnx(policy, out / f"{group}.onnx")
    model = next(m for m in actor.modules() if isinstance(m, AttentionGain))
    assert policy.policy.layout == layout
    scripted, onnx_policy = torch.jit.load(str(out / f"{group}.pt")), OnnxAgentPolicy(out / f"{group}.onnx")
    return actor, model, agent, policy, scripted, onnx_policy


def random_game_observation(model, generator):
    """[BATCH, n_agents, ...] observations in the game's format (about half the slots visible)."""
    obs = {
        name: torch.rand(BATCH, *model.input_spec[key].shape, generator=generator) * 2 - 1
        for name, key in zip(model.input_names, model.in_keys)
    }
    if model.layout.name == "structured":
        obs["neighbour_mask"] = (obs["neighbour_mask"] < 0.0).float()
        return obs
    observation = obs["observation"]
    flags = model.layout.flag_index[model.layout.flag_index < observation.shape[-1]]
    observation[..., flags] = (torch.rand(*observation.shape[:-1], len(flags), generator=generator) < 0.7).float()
    return obs


def hide_slots(model, obs, hidden):
    """The game's observation with the neighbour slots where ``hidden`` [..., P] masked out;
    their states stay (random), the model must ignore them."""
    if model.layout.name == "structured":
        return {**obs, "neighbour_mask": torch.where(hidden, 0.0, obs["neighbour_mask"])}
    flags = model.layout.flag_index[model.layout.flag_index < obs["observation"].shape[-1]]
    observation = obs["observation"].clone()
    observation[..., flags] = torch.where(hidden, 0.0, observation[..., flags])
    return {"observation": observation}


def benchmarl_actions(actor, model, obs):
    keys = {name: key for name, key in zip(model.input_names, model.in_keys)}
    td = TensorDict({keys[name]: x for name, x in obs.items()}, batch_size=[BATCH])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        actor(td)
    return td[model.agent_group, "action"], td[model.agent_group, "loc"]


def test_exported_policies_equal_benchmarl_for_any_neighbour_count(exported):
    actor, model, agent, policy, scripted, onnx_policy = exported
    generator = torch.Generator().manual_seed(0)
    slots = policy.policy.tokens.game_neighbours
    assert policy.max_neighbours == slots
    worst = {"eager loc": 0.0, "torchscript": 0.0, "onnx": 0.0}
    for n_neighbours in sorted({0, 1, slots // 2, slots}):
        obs = random_game_observation(model, generator)
        # Agent `agent` keeps n_neighbours random slots, in random order; BenchMARL sees the
        # same neighbours with every other slot masked.
        order = torch.rand(BATCH, slots, generator=generator).argsort(-1)[:, :n_neighbours]
        hidden = torch.ones(BATCH, model.n_agents, slots, dtype=torch.bool)
        hidden[:, agent].scatter_(-1, order, False)
        obs = hide_slots(model, obs, hidden)
        actions, locs = benchmarl_actions(actor, model, obs)
        own, neighbours, mask = policy.policy.tokens.from_observation({k: v[:, agent] for k, v in obs.items()})
        for b in range(BATCH):  # the exported modules take one robot's inputs, no batch
            inputs = (own[b], neighbours[b, order[b]], mask[b, order[b]])
            assert inputs[1].shape == (n_neighbours, policy.neighbour_width)
            expected = actions[b, agent]
            differences = {
                "eager loc": (policy.policy.loc(*inputs) - locs[b, agent]).abs().max().item(),
                "torchscript": (scripted(*inputs) - expected).abs().max().item(),
                "onnx": float(np.abs(onnx_policy(*(x.numpy() for x in inputs)) - expected.numpy()).max()),
            }
            worst = {k: max(worst[k], differences[k]) for k in worst}
    print(f"{policy.policy.layout} share_params={model.share_params} agent {agent}: max abs difference", worst)
    assert max(worst.values()) <= TOLERANCE, worst
    assert actions.abs().max() > 0.1  # not a trivially small action


def test_masked_neighbours_do_not_matter_and_boolean_masks_work(exported):
    _, _, _, policy, scripted, onnx_policy = exported
    generator = torch.Generator().manual_seed(1)
    own, neighbours, mask = example_inputs(policy, policy.max_neighbours, generator)
    mask[0], mask[1] = 1.0, 0.0
    noise = 50 * torch.randn(neighbours.shape, generator=generator)
    moved = torch.where(mask.bool().unsqueeze(-1), neighbours, noise)
    for run in (policy, scripted, lambda *x: torch.from_numpy(onnx_policy(*(a.numpy() for a in x)))):
        before = run(own, neighbours, mask)
        assert torch.equal(run(own, moved, mask), before)
        assert torch.equal(run(own, neighbours, mask.bool()), before)
        nudged = neighbours.clone()
        nudged[0] += 0.1  # a visible neighbour does matter
        assert not torch.equal(run(own, nudged, mask), before)


def test_bad_inputs_are_refused_with_value_and_expected_shape(exported):
    _, _, _, policy, scripted, onnx_policy = exported
    own, neighbours, mask = example_inputs(policy, policy.max_neighbours + 1)
    m_max, width, own_width = policy.max_neighbours, policy.neighbour_width, policy.own_width
    neighbours_ok, mask_ok = neighbours[:m_max], mask[:m_max]
    cases = [
        ((own, neighbours, mask), f"M = {m_max + 1} rows; expected at most max_neighbours = {m_max}"),
        ((own[:-1], neighbours_ok, mask_ok), rf"own_state has shape \[{own_width - 1}\]; expected \[{own_width}\]"),
        (
            (own, neighbours_ok[:, :-1], mask_ok),
            rf"neighbour_states has shape \[{m_max}, {width - 1}\]; expected \[M, {width}\]",
        ),
        ((own, neighbours_ok, mask_ok[:-1]), rf"neighbour_mask has shape \[{m_max - 1}\]; expected \[M\] = \[{m_max}"),
    ]
    for inputs, message in cases:
        for run in (policy, scripted):
            with pytest.raises((ValueError, torch.jit.Error), match=message):
                run(*inputs)
        with pytest.raises(ValueError, match=message):
            onnx_policy(*(x.numpy() for x in inputs))
    # onnxruntime itself refuses a wrong state width, naming the input and the expected size
    feed = dict(zip(("own_state", "neighbour_states", "neighbour_mask"), (own[:-1], neighbours_ok, mask_ok)))
    feed = {name: x.numpy() for name, x in feed.items()}
    with pytest.raises(Exception, match=rf"own_state(.|\n)*Expected: {own_width}"):
        onnx_policy.session.run(None, feed)


@pytest.mark.parametrize("bound", ["one", "more than the game"])
def test_other_max_neighbours_and_the_written_spec(exported, tmp_path, bound):
    actor, _, agent, policy, _, _ = exported
    max_neighbours = 1 if bound == "one" else policy.max_neighbours + 3
    other = agent_policy(actor, agent, max_neighbours=max_neighbours)
    to_onnx(other, tmp_path / "other.onnx")
    scripted = to_torchscript(other, tmp_path / "other.pt")
    runner = OnnxAgentPolicy(tmp_path / "other.onnx")
    generator = torch.Generator().manual_seed(2)
    for n_neighbours in (0, max_neighbours):
        inputs = example_inputs(other, n_neighbours, generator)
        expected = other(*inputs)
        assert (scripted(*inputs) - expected).abs().max() <= TOLERANCE
        assert np.abs(runner(*(x.numpy() for x in inputs)) - expected.numpy()).max() <= TOLERANCE
    with pytest.raises(ValueError, match=f"expected at most max_neighbours = {max_neighbours}"):
        runner(*(x.numpy() for x in example_inputs(other, max_neighbours + 1)))
    extra = {METADATA_KEY: ""}
    torch.jit.load(str(tmp_path / "other.pt"), _extra_files=extra)
    spec = json.loads(extra[METADATA_KEY])
    assert spec == runner.spec
    assert spec["max_neighbours"] == max_neighbours
    assert [i["name"] for i in spec["inputs"]] == ["own_state", "neighbour_states", "neighbour_mask"]
    assert spec["inputs"][1]["shape"] == ["M", policy.neighbour_width]


def test_cli_writes_the_json_next_to_the_files(tmp_path):
    main([str(REPO / GAMES["pursuit_evasion"][0]), "--out", str(tmp_path / "pursuer"), "--max-neighbours", "7"])
    summary = json.loads((tmp_path / "pursuer.json").read_text())
    assert {p.name for p in tmp_path.iterdir()} == {"pursuer.pt", "pursuer.onnx", "pursuer.json"}
    assert summary["group"] == "pursuer" and summary["max_neighbours"] == 7 and summary["agent"] == 0
    assert summary["inputs"][0]["shape"] == [8]  # own vel, own pos, 2 obstacles
    assert summary["command"].startswith("python -m benchmarl_gaingain.agent_export")
    assert summary["versions"]["torch"]


def test_other_layouts_and_bad_agents_are_refused():
    model = simple_tag_model(out="logits")
    bounds = torch.ones(2)
    with pytest.raises(ValueError, match="got layout 'simple_tag'"):
        AgentPolicy(model, 0, -bounds, bounds)
    with pytest.raises(ValueError, match=r"agent=5: expected an agent index in \[0, 3\)"):
        AgentPolicy(simple_tag_model(out="logits", token_layout="simple_tag"), 5, -bounds, bounds)


POLICY_FILE = REPO / GAMES["pursuit_evasion"][0]


def test_an_agent_outside_the_team_is_refused_by_value_and_range(tmp_path):
    with pytest.raises(ValueError, match=r"agent=5: expected an agent index in \[0, 3\) of group 'pursuer'"):
        main([str(POLICY_FILE), "--out", str(tmp_path / "pursuer"), "--agent", "5"])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "option, value, message",
    [
        ("--agent", "-1", "-1: expected an integer of at least 0"),
        ("--max-neighbours", "0", "0: expected an integer of at least 1"),
    ],
)
def test_meaningless_options_are_refused_by_the_command_line(tmp_path, capsys, option, value, message):
    with pytest.raises(SystemExit):
        main([str(POLICY_FILE), "--out", str(tmp_path / "pursuer"), option, value])
    assert f"argument {option}: {message}" in capsys.readouterr().err


def fake_exporter(content):
    def export(policy, path):
        Path(path).write_text(content)

    return export


def test_existing_files_are_replaced_only_with_overwrite(tmp_path, monkeypatch):
    monkeypatch.setattr(agent_export, "to_torchscript", fake_exporter("torchscript"))
    monkeypatch.setattr(agent_export, "to_onnx", fake_exporter("onnx"))
    (tmp_path / "pursuer.json").write_text("an earlier export's")
    existing = rf"{re.escape(str(tmp_path))} already holds pursuer.json; pass --overwrite"
    with pytest.raises(OutputExistsError, match=existing):
        main([str(POLICY_FILE), "--out", str(tmp_path / "pursuer")])
    assert {path.name for path in tmp_path.iterdir()} == {"pursuer.json"}
    main([str(POLICY_FILE), "--out", str(tmp_path / "pursuer"), "--overwrite"])
    assert {path.name for path in tmp_path.iterdir()} == {"pursuer.pt", "pursuer.onnx", "pursuer.json"}
    assert (tmp_path / "pursuer.onnx").read_text() == "onnx"
    assert json.loads((tmp_path / "pursuer.json").read_text())["group"] == "pursuer"


def test_an_interrupted_export_leaves_none_of_its_files(tmp_path, monkeypatch):
    def interrupted(policy, path):
        raise KeyboardInterrupt

    monkeypatch.setattr(agent_export, "to_onnx", interrupted)  # after the TorchScript file is written
    with pytest.raises(KeyboardInterrupt):
        main([str(POLICY_FILE), "--out", str(tmp_path / "pursuer")])
    assert list(tmp_path.iterdir()) == []
