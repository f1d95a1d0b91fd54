"""The radius GNN baseline: edges exactly within edge_radius, permutation equivariance, BenchMARL's
model contract, hydra composition, one-iteration MAPPO runs on gaingain/simple_tag_3v3, and edges
read from the 3v3 game's visibility flags."""

import itertools

import pytest
import torch
import vmas
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig, model_config_registry
from tensordict import TensorDict
from torch_geometric.nn.conv import GATv2Conv, GraphConv
from torchrl.data import Composite, Unbounded

from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.tasks.simple_tag_3v3 import SimpleTag3v3Scenario, SimpleTag3v3Task, teammate_flag_indices
from gain_specs import group_spec
from test_plugin import run_and_assert_every_group_trained, tiny_experiment_config

GROUP, N_AGENTS, OBS_SIZE = "pursuer", 3, 33
ACTIONS = Composite({GROUP: Composite({"action": Unbounded(shape=(N_AGENTS, 2))}, shape=(N_AGENTS,))})


def make_model(input_spec=None, out_features=4, n_agents=N_AGENTS, centralised=False, share_params=True,
               input_has_agent_dim=True, **config):
    cfg = RadiusGnnConfig.get_from_yaml()
    for key, value in config.items():
        setattr(cfg, key, value)
    cfg.__post_init__()
    pooled = centralised and share_params
    output_spec = (
        Composite({"out": Unbounded(shape=(out_features,))})
        if pooled
        else group_spec(GROUP, n_agents, out=(out_features,))
    )
    return cfg.get_model(
        input_spec=input_spec or group_spec(GROUP, n_agents, observation=(OBS_SIZE,)),
        output_spec=output_spec,
        agent_group=GROUP,
        input_has_agent_dim=input_has_agent_dim,
        n_agents=n_agents,
        centralised=centralised,
        share_params=share_params,
        device="cpu",
        action_spec=ACTIONS,
    )


def observation(batch, n_agents=N_AGENTS, spread=1.0, generator=None):
    obs = torch.randn(*batch, n_agents, OBS_SIZE, generator=generator)
    obs[..., 2:4] = (torch.rand(*batch, n_agents, 2, generator=generator) * 2 - 1) * spread
    return obs


def run(model, obs):
    td = TensorDict({(GROUP, "observation"): obs}, batch_size=obs.shape[:-2])
    return model(td).get(model.out_key)


def edge_set(model, obs):
    """The edges that reach an agent (not the sink node that takes those beyond the radius)."""
    graph = model.graph(TensorDict({(GROUP, "observation"): obs}, batch_size=obs.shape[:-2]))
    n_nodes = obs.shape[:-1].numel()
    assert graph.x.shape[0] == n_nodes + 1
    return {(s, t) for s, t in graph.edge_index.t().tolist() if t < n_nodes}


# ------------------------------------------------------------------ the graph
@pytest.mark.parametrize("self_loops", [True, False])
@pytest.mark.parametrize("radius", [0.4, 1.0])
def test_edges_are_exactly_the_pairs_within_the_radius(self_loops, radius):
    n = 6
    model = make_model(group_spec(GROUP, n, observation=(OBS_SIZE,)), n_agents=n, self_loops=self_loops,
                       edge_radius=radius)
    obs = observation((16,), n_agents=n, generator=torch.Generator().manual_seed(0))
    pos = obs[..., 2:4]
    expected = {
        (b * n + j, b * n + i)
        for b, i, j in itertools.product(range(16), range(n), range(n))
        if (i != j or self_loops) and torch.linalg.vector_norm(pos[b, i] - pos[b, j]) <= radius
    }
    edges = edge_set(model, obs)
    assert edges == expected
    assert 0 < len(edges) < 16 * n * n  # the radius does remove edges


def test_an_agent_exactly_at_the_radius_is_linked_and_just_beyond_it_is_not():
    model = make_model(self_loops=False)
    obs = torch.zeros(1, N_AGENTS, OBS_SIZE)
    obs[0, :, 2:4] = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, -1.0001]])
    assert edge_set(model, obs) == {(0, 1), (1, 0)}


def test_an_agent_beyond_the_radius_neither_sends_nor_receives():
    torch.manual_seed(0)
    model = make_model(encoder_num_cells=[16])
    obs = observation((32,), spread=0.3)
    obs[:, 0, 2:4] = 5.0  # agent 0 far from the others
    before = run(model, obs)
    moved = obs.clone()
    moved[:, 0, 4:] = torch.randn(32, OBS_SIZE - 4) * 3
    after = run(model, moved)
    assert torch.equal(after[:, 1:], before[:, 1:])
    assert not torch.equal(after[:, 0], before[:, 0])
    # Within the radius of the others, the same change reaches them.
    near, near_moved = obs.clone(), moved.clone()
    near[:, 0, 2:4] = near_moved[:, 0, 2:4] = obs[:, 1, 2:4]
    assert (run(model, near_moved)[:, 1:] != run(model, near)[:, 1:]).any(-1).all()


def test_vmap_over_the_model_matches_a_loop():
    """torchrl's GAE evaluates the critic under torch.vmap over [step, next step]."""
    torch.manual_seed(0)
    model = make_model(centralised=True)
    obs = observation((2, 16))
    td = TensorDict({(GROUP, "observation"): obs}, batch_size=(2, 16))
    mapped = torch.vmap(model, (0,))(td).get(model.out_key)
    torch.testing.assert_close(mapped, torch.stack([run(model, obs[0]), run(model, obs[1])]))


@pytest.mark.parametrize("seed", [0, 1])
def test_permuting_the_agents_permutes_the_actions(seed):
    torch.manual_seed(seed)
    model = make_model()
    obs = observation((64,), spread=0.6)
    perm = torch.randperm(N_AGENTS)
    torch.testing.assert_close(run(model, obs[:, perm]), run(model, obs)[:, perm], rtol=1e-5, atol=1e-6)


def test_position_key_gives_benchmarl_edge_attributes():
    inputs = group_spec(GROUP, N_AGENTS, features=(5,), pos=(2,))
    model = make_model(inputs, position_key="pos", pos_features=2, position_slice=None)
    td = TensorDict(
        {(GROUP, "features"): torch.randn(8, N_AGENTS, 5), (GROUP, "pos"): torch.rand(8, N_AGENTS, 2) * 0.5},
        batch_size=(8,),
    )
    graph = model.graph(td)
    source, target = graph.edge_index  # all within the radius: none goes to the sink node
    flat_pos = td[GROUP, "pos"].reshape(-1, 2)
    # BenchMARL's Cartesian + Distance transforms: [pos_source - pos_target, distance]
    relative = flat_pos[source] - flat_pos[target]
    torch.testing.assert_close(graph.edge_attr[:, :2], relative)
    torch.testing.assert_close(graph.edge_attr[:, 2], torch.linalg.vector_norm(relative, dim=-1))
    assert graph.x.shape == (8 * N_AGENTS + 1, 7)  # features and the position; + the sink node
    assert model(td).get(model.out_key).shape == (8, N_AGENTS, 4)


# ------------------------------------------------------------------ BenchMARL's model contract
@pytest.mark.parametrize("share_params", [True, False])
@pytest.mark.parametrize("centralised", [False, True])
def test_output_shapes_follow_benchmarls_contract(share_params, centralised):
    model = make_model(centralised=centralised, share_params=share_params)
    out = run(model, observation((5, 7)))
    pooled = centralised and share_params
    assert out.shape == ((5, 7, 4) if pooled else (5, 7, N_AGENTS, 4))
    assert len(model.gnns) == (1 if share_params else N_AGENTS)
    # what conf/model/layers/radius_gnn.yaml asks for (the paper's [256, 256, 256] encoder and GATv2)
    config = RadiusGnnConfig.get_from_yaml()
    encoder_widths = [m.out_features for m in model.gnns[0].encoder if isinstance(m, torch.nn.Linear)]
    assert encoder_widths == list(config.encoder_num_cells)
    assert type(model.gnns[0].conv) is config.gnn_class is GATv2Conv


def test_unshared_parameters_act_per_agent():
    torch.manual_seed(0)
    model = make_model(share_params=False, encoder_num_cells=[8])
    obs = observation((4,), spread=0.2)
    same = obs[:, :1].expand(-1, N_AGENTS, -1).clone()  # identical agents at one place
    out = run(model, same)
    assert not torch.allclose(out[:, 0], out[:, 1])


def test_global_state_input_is_rejected():
    with pytest.raises(ValueError, match="agent dimension"):
        make_model(Composite({"state": Unbounded(shape=(10,))}), centralised=True, input_has_agent_dim=False)


@pytest.mark.parametrize(
    "config, message",
    [
        (dict(topology="from_pos"), "torch_cluster"),
        (dict(edge_radius=-1.0), "edge_radius"),
        (dict(position_slice=[3, 3]), "position_slice"),
        (dict(encoder_num_cells=[256, 0]), "encoder_num_cells"),
        (dict(position_slice=None), "needs the agents' positions"),
        (dict(edge_radius=None), "only with a finite edge_radius"),
        (dict(position_key="observation", pos_features=33), "both give the positions"),
    ],
)
def test_config_errors_name_the_field(config, message):
    with pytest.raises(ValueError, match=message):
        make_model(**config)


@pytest.mark.parametrize(
    "config, message",
    [
        (dict(position_slice=[32, 34]), "reaches past"),
        (dict(position_key="pos", pos_features=2, position_slice=None), "not one of the model's inputs"),
        (dict(gnn_class=GraphConv, gnn_kwargs={}, position_key="observation", pos_features=33,
              position_slice=None), "takes no edge_dim"),
    ],
)
def test_model_errors_name_the_problem(config, message):
    with pytest.raises(ValueError, match=message):
        make_model(**config)


# ------------------------------------------------------------------ through BenchMARL
@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(model_config_registry, "radius_gnn", RadiusGnnConfig)
    monkeypatch.setitem(task_config_registry, "gaingain/simple_tag_3v3", SimpleTag3v3Task.SIMPLE_TAG_3V3)


def test_hydra_composes_radius_gnn_on_the_3v3_task(registered):
    from benchmarl.hydra_config import load_model_config_from_hydra, load_task_config_from_hydra
    from hydra import compose, initialize_config_module

    with initialize_config_module(config_module="benchmarl.conf", version_base=None):
        cfg = compose(
            config_name="config",
            overrides=["algorithm=mappo", "model=layers/radius_gnn", "model@critic_model=layers/mlp_3x256",
                       "task=gaingain/simple_tag_3v3"],
            return_hydra_config=True,
        )
    model = load_model_config_from_hydra(cfg.model)
    assert isinstance(model, RadiusGnnConfig) and list(model.position_slice) == [2, 4]
    critic = load_model_config_from_hydra(cfg.critic_model)
    assert isinstance(critic, MlpConfig) and list(critic.num_cells) == [256, 256, 256]
    with pytest.warns(UserWarning, match="TaskConfig python dataclass not found"):
        task = load_task_config_from_hydra(cfg.task, cfg.hydra.runtime.choices.task)
    assert task.config["catch_radius"] == 0.125 and task.config["max_steps"] == 100


@pytest.mark.parametrize(
    "actor, critic", [("radius_gnn", "mlp"), ("mlp", "mlp"), ("radius_gnn", "radius_gnn")]
)
def test_one_mappo_iteration_on_the_3v3_task(tmp_path, actor, critic):
    configs = {"radius_gnn": RadiusGnnConfig.get_from_yaml, "mlp": MlpConfig.get_from_yaml}
    experiment_config = tiny_experiment_config(tmp_path)
    with pytest.warns(UserWarning, match="TaskConfig python dataclass not found"):
        task = SimpleTag3v3Task.SIMPLE_TAG_3V3.get_from_yaml()
    experiment = Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=configs[actor](),
        critic_model_config=configs[critic](),
        seed=0,
        config=experiment_config,
    )
    assert set(experiment.group_map) == {"pursuer", "evader"}
    run_and_assert_every_group_trained(experiment)


# ------------------------------------------------------------------ edges from visibility flags
def pursuer_observations(num_envs=64):
    """Pursuer observations [envs, 3, 33] of the real 3v3 game after a few random steps."""
    env = vmas.make_env(scenario=SimpleTag3v3Scenario(), num_envs=num_envs, seed=0)
    env.reset()
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        obs = env.step([torch.rand(num_envs, 2, generator=generator) * 2 - 1 for _ in env.agents])[0]
    return torch.stack(obs[:N_AGENTS], dim=1)


def test_flags_of_the_nominal_game_give_todays_graph_and_outputs():
    torch.manual_seed(0)
    model = make_model(encoder_num_cells=[16])
    obs = pursuer_observations()
    edges, out = edge_set(model, obs), run(model, obs)
    model.set_edge_flag_indices(teammate_flag_indices("pursuer"))
    assert edge_set(model, obs) == edges
    assert torch.equal(run(model, obs), out)
    assert len(edges) < 64 * N_AGENTS * N_AGENTS  # some pairs out of range: the flags did decide


def test_a_dropped_link_cuts_the_edge_and_changes_the_actions():
    torch.manual_seed(0)
    model = make_model(encoder_num_cells=[16], edge_flag_indices={GROUP: teammate_flag_indices(GROUP)})
    obs = pursuer_observations()
    linked = (obs[:, 0, 12] == 1) & (obs[:, 1, 12] == 1)  # pursuer_0 and pursuer_1 see each other
    assert linked.any()
    dropped = obs.clone()
    dropped[:, 0, 8:13] = 0  # pursuer_0's block for pursuer_1, as the task drops it
    dropped[:, 1, 8:13] = 0  # pursuer_1's block for pursuer_0
    envs = linked.nonzero().flatten().tolist()
    removed = edge_set(model, obs) - edge_set(model, dropped)
    assert removed == {(b * N_AGENTS + s, b * N_AGENTS + t) for b in envs for s, t in ((0, 1), (1, 0))}
    changed = (run(model, dropped) != run(model, obs)).any(-1)  # [envs, agents]
    assert changed[envs, :2].all() and not changed[~linked].any()
    # The radius graph alone keeps the edge: positions did not move.
    plain = make_model(encoder_num_cells=[16])
    assert edge_set(plain, dropped) == edge_set(plain, obs)


def test_a_one_sided_drop_cuts_only_the_edge_into_the_agent_that_lost_the_flag():
    torch.manual_seed(0)
    model = make_model(encoder_num_cells=[16], edge_flag_indices={GROUP: teammate_flag_indices(GROUP)})
    obs = pursuer_observations()
    linked = (obs[:, 0, 12] == 1) & (obs[:, 1, 12] == 1)
    dropped = obs.clone()
    dropped[:, 0, 8:13] = 0  # only pursuer_0 loses its view of pursuer_1
    envs = linked.nonzero().flatten().tolist()
    removed = edge_set(model, obs) - edge_set(model, dropped)
    # edges are (source, target): pursuer_1 -> pursuer_0 goes, pursuer_0 -> pursuer_1 stays
    assert removed == {(b * N_AGENTS + 1, b * N_AGENTS) for b in envs}
    assert {(b * N_AGENTS, b * N_AGENTS + 1) for b in envs} <= edge_set(model, dropped)


def test_edge_flag_indices_must_match_the_team_and_the_input():
    with pytest.raises(ValueError, match=r"expected 2 indices \(one per teammate\) in \[0, 33\)"):
        make_model(edge_flag_indices={GROUP: [12]})
    with pytest.raises(ValueError, match="edge_flag_indices"):
        make_model(edge_flag_indices={GROUP: [12, 40]})
    with pytest.raises(ValueError, match="non-negative ints"):
        make_model(edge_flag_indices={GROUP: [-1, 17]})
    with pytest.raises(ValueError, match="expected a dict group"):
        make_model(edge_flag_indices=[12, 17])  # one list would serve every group, each with other flags
    with pytest.raises(ValueError, match="no entry for group 'pursuer'"):
        make_model(edge_flag_indices={"evader": teammate_flag_indices("evader")})
