"""Relayed neighbour states (``models/relay.py``): what linked teammates sense, relative to the
agent, each entity once; strictly local to the communication graph, bit for bit."""

import numpy as np
import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.models import MlpConfig

from benchmarl_gaingain.export_policies import policy_folder
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.relay import PursuitEvasionRelay
from benchmarl_gaingain.policy_io import attention_gain_actor
from test_plugin import run_and_assert_every_group_trained, tiny_simple_tag_run
from test_robotarium_transfer import experiment_for, random_observations
from test_simple_tag_3v3 import agent, place, vmas_env

SIZES = {"pursuer": 3, "evader": 3}
# pursuer_0 senses pursuer_1 (0.8 m) only; pursuer_1 senses evader_0 (0.7 m) and pursuer_2
# (0.9 m); pursuer_2 senses evader_1 (0.5 m), which no agent linked to pursuer_0 senses.
PLACES = {
    "pursuer_0": (-0.9, 0.0), "pursuer_1": (-0.1, 0.0), "pursuer_2": (0.8, 0.0),
    "evader_0": (-0.1, 0.7), "evader_1": (0.8, 0.5), "evader_2": (-0.9, -0.95),
}
VELOCITIES = {"evader_0": (0.3, -0.2), "evader_1": (-0.5, 0.1), "evader_2": (0.05, 0.4)}


def pursuer_observations(**options):
    env = vmas_env(**options)
    env.reset()
    place(env, PLACES, VELOCITIES)
    return torch.stack([env.scenario.observation(agent(env, f"pursuer_{i}"))[0] for i in range(3)])


def blocks(obs, agent_index):
    return obs[agent_index, 8:].view(5, 5)  # pursuer_0's blocks: pursuer_1, pursuer_2, evader_0..2


def test_relay_adds_what_linked_teammates_sense_and_nothing_else():
    local = pursuer_observations()
    full = pursuer_observations(full_observation_teams=["pursuer"])
    relayed = PursuitEvasionRelay(33, "pursuer", SIZES)(local, comm_radius=None)
    mine, truth, own = blocks(relayed, 0), blocks(full, 0), blocks(local, 0)
    assert own[:, 4].tolist() == [1, 0, 0, 0, 1]  # pursuer_0 itself senses pursuer_1 and evader_2
    # via pursuer_1: pursuer_2 and evader_0, as the full observation has them (rounding aside)
    assert mine[:, 4].tolist() == [1, 1, 1, 0, 1]
    torch.testing.assert_close(mine[[1, 2]], truth[[1, 2]], atol=1e-6, rtol=0)
    assert torch.equal(mine[[0, 4]], own[[0, 4]])  # what it senses itself, bit for bit
    assert torch.equal(mine[3], torch.zeros(5))  # evader_1: only pursuer_2 senses it, not linked
    # a communication radius of 0.5 m cuts the link to pursuer_1 (0.8 m): nothing is relayed
    assert torch.equal(PursuitEvasionRelay(33, "pursuer", SIZES)(local, comm_radius=0.5), local)
    # batched like a rollout [*batch, n_agents, obs]: the same per environment
    batch = torch.stack([local, local.flip(0)])
    assert torch.equal(PursuitEvasionRelay(33, "pursuer", SIZES)(batch, None)[0], relayed)


def relay_actor(tmp_path, comm_radius=None):
    model = AttentionGainConfig.get_from_yaml()
    model.relay_teammates, model.comm_radius = True, comm_radius
    experiment = experiment_for(tmp_path, model=model)
    generator = torch.Generator().manual_seed(3)
    with torch.no_grad():  # trained-looking weights, so that every input matters
        for parameter in experiment.group_policies["pursuer"].parameters():
            parameter.add_(0.5 * torch.randn(parameter.shape, generator=generator))
    return attention_gain_actor(experiment.group_policies["pursuer"])[0], experiment


@pytest.mark.parametrize("comm_radius", [None, 0.9])
def test_an_agent_outside_the_communication_ball_cannot_change_the_action(tmp_path, comm_radius):
    model, _ = relay_actor(tmp_path, comm_radius)
    rng = np.random.default_rng(4)
    obs = torch.tensor(random_observations(rng, 64, 3), dtype=torch.float32)
    obs[:, 0, 8:13] = torch.tensor([0.5, 0.3, 0.0, 0.0, 1.0])  # pursuer_0 senses pursuer_1 at 0.58 m
    obs[:, 0, 13:18] = 0.0  # and not pursuer_2
    with torch.no_grad():
        action = model.feedback({"observation": obs})
        perturbed = obs.clone()
        perturbed[:, 2] = torch.tensor(random_observations(rng, 64, 3)[:, 2], dtype=torch.float32)
        outside = model.feedback({"observation": perturbed})
        assert torch.equal(outside[:, 0], action[:, 0])  # bit for bit
        # what pursuer_1 (linked) senses and pursuer_0 does not reaches pursuer_0
        relayed_view = obs.clone()
        relayed_view[:, 0, 18:23] = 0.0  # pursuer_0 no longer senses evader_0 ...
        relayed_view[:, 1, 18:23] = torch.tensor([0.2, -0.4, 0.7, 0.1, 1.0])  # ... pursuer_1 does
        assert not torch.equal(model.feedback({"observation": relayed_view})[:, 0], action[:, 0])
        # and where pursuer_0 senses it itself, pursuer_1's view of it cannot change anything
        own_view = relayed_view.clone()
        own_view[:, 0, 18:23] = torch.tensor([0.3, 0.3, 0.2, 0.2, 1.0])
        again = own_view.clone()
        again[:, 1, 18:23] = torch.tensor([-0.9, 0.1, -1.0, 0.6, 1.0])
        assert torch.equal(model.feedback({"observation": own_view})[:, 0], model.feedback({"observation": again})[:, 0])


def test_relay_trains_with_mappo(tmp_path):
    _, experiment = relay_actor(tmp_path)
    run_and_assert_every_group_trained(experiment)


def test_relay_on_another_layout_is_refused(tmp_path):
    model = AttentionGainConfig.get_from_yaml()
    model.relay_teammates = True
    with pytest.raises(ValueError, match="relay_teammates=true relays simple_tag_3v3 observations .*'simple_tag'"):
        tiny_simple_tag_run(tmp_path, MappoConfig.get_from_yaml(), model, MlpConfig.get_from_yaml())
    with pytest.raises(ValueError, match="AttentionGainConfig.relay_teammates='yes': expected true or false"):
        AttentionGainConfig(num_cells=[8], beta_class=torch.nn.Tanh, chi_class=torch.nn.Tanh,
                            psi_class=torch.nn.Tanh, relay_teammates="yes")


def test_a_teammate_sensed_beyond_comm_radius_relays_nothing(tmp_path):
    model, _ = relay_actor(tmp_path, comm_radius=0.5)
    rng = np.random.default_rng(5)
    obs = torch.tensor(random_observations(rng, 64, 3), dtype=torch.float32)
    obs[:, 0, 8:13] = torch.tensor([0.5, 0.3, 0.0, 0.0, 1.0])  # pursuer_1 sensed, 0.58 m: no link
    obs[:, 0, 13:18] = 0.0
    perturbed = obs.clone()
    perturbed[:, 1:] = torch.tensor(random_observations(rng, 64, 3)[:, 1:], dtype=torch.float32)
    with torch.no_grad():
        assert torch.equal(model.feedback({"observation": perturbed})[:, 0], model.feedback({"observation": obs})[:, 0])


def test_a_relayed_run_is_its_own_architecture(tmp_path):
    _, experiment = relay_actor(tmp_path)
    assert policy_folder(tmp_path / "policies", experiment).name == "attention_gain_relay"
