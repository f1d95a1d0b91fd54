"""Behaviour of the attention feedback gain: locality, permutations, team size, BenchMARL's
model contract and construction errors."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded

from benchmarl_gaingain.models.attention_gain import masked_neighbours
from gain_specs import (
    action_spec,
    flat_model,
    group_spec,
    make_model,
    pursuit_evasion_model,
    random_observation,
    simple_tag_model,
)


def act(model, obs):
    td = TensorDict({model.in_keys[0]: obs}, batch_size=obs.shape[:-2])
    return model(td).get(model.out_key)


# ------------------------------------------------------------------ the distributed property
def _simple_tag_entity_blocks(n_landmarks, n_others):
    """(position slice, velocity slice or None) of each non-self entity in the observation."""
    blocks = [(slice(4 + 2 * i, 6 + 2 * i), None) for i in range(n_landmarks)]
    start = 4 + 2 * n_landmarks
    return blocks + [(slice(start + 2 * j, start + 2 * j + 2), None) for j in range(n_others)]


@pytest.mark.parametrize("radius", [0.3, 0.7, 1.2])
@pytest.mark.parametrize("teams", [(3, 1), (2, 4)])
@pytest.mark.parametrize("gain_layer_width", [None, 16])
def test_non_neighbour_state_leaves_actions_bit_identical(radius, teams, gain_layer_width):
    n_adv, n_good = teams
    torch.manual_seed(0)
    model = simple_tag_model(n_adversaries=n_adv, n_good=n_good, comm_radius=radius, gain_layer_width=gain_layer_width)
    obs = random_observation(model, batch=(64,))
    before = act(model, obs)
    n_others = n_adv + n_good - 1
    changed_any_neighbour = False
    for pos, _ in _simple_tag_entity_blocks(2, n_others):
        rel = obs[..., pos]
        outside = rel.norm(dim=-1, keepdim=True) > radius
        # Push every non-neighbour further away and turn it: it must stay invisible.
        perturbed = obs.clone()
        perturbed[..., pos] = torch.where(outside, rel * 1.7 + 0.3 * rel.sign(), rel)
        assert torch.equal(act(model, perturbed), before)
        # Moving a neighbour (within the radius) changes the action of the agent that sees it.
        nudged = obs.clone()
        nudged[..., pos] = torch.where(outside, rel, rel * 0.9)
        inside_rows = (~outside).squeeze(-1)
        if inside_rows.any():
            changed = (act(model, nudged) != before).any(-1)
            assert changed[inside_rows].all()
            changed_any_neighbour = True
    assert changed_any_neighbour


def test_non_neighbour_velocity_is_ignored():
    torch.manual_seed(1)
    model = simple_tag_model(n_adversaries=3, n_good=2, comm_radius=0.5)
    obs = random_observation(model, batch=(128,))
    before = act(model, obs)
    good_pos = [slice(4 + 4 + 2 * (2 + j), 4 + 4 + 2 * (2 + j) + 2) for j in range(2)]
    perturbed = obs.clone()
    for j, pos in enumerate(good_pos):
        vel = slice(obs.shape[-1] - 4 + 2 * j, obs.shape[-1] - 2 + 2 * j)
        far = obs[..., pos].norm(dim=-1, keepdim=True) > 0.5
        perturbed[..., vel] = torch.where(far, obs[..., vel] + 5.0, obs[..., vel])
    assert torch.equal(act(model, perturbed), before)


@pytest.mark.parametrize("n_agents", [2, 5])
def test_flat_layout_teammate_beyond_radius_is_invisible(n_agents):
    torch.manual_seed(2)
    model = flat_model(n_agents, token_layout="flat", position_slice=[0, 2], comm_radius=1.0)
    obs = torch.randn(32, n_agents, 6)
    obs[:, 0, :2] = 10.0  # agent 0 is far from everyone
    before = act(model, obs)
    moved = obs.clone()
    moved[:, 0, 2:] = torch.randn(32, 4) * 3  # its other features change, it stays far
    after = act(model, moved)
    assert torch.equal(after[:, 1:], before[:, 1:])
    assert not torch.equal(after[:, 0], before[:, 0])  # its own action does depend on itself


def test_structured_layout_masked_slot_is_invisible():
    model = make_model(
        group_spec("agents", 4, own_state=(3,), neighbour_states=(5, 3), neighbour_mask=(5,)),
        group_spec("agents", 4, param=(2,)),
        Composite({"agents": Composite({"action": Unbounded(shape=(4, 2))}, shape=(4,))}),
        group="agents",
        n_agents=4,
    )
    assert model.layout.name == "structured"
    own, neigh = torch.randn(16, 4, 3), torch.randn(16, 4, 5, 3)
    mask = torch.rand(16, 4, 5) > 0.5

    def run(n):
        td = TensorDict(
            {("agents", "own_state"): own, ("agents", "neighbour_states"): n, ("agents", "neighbour_mask"): mask},
            batch_size=(16,),
        )
        return model(td).get(model.out_key)

    before = run(neigh)
    assert torch.equal(run(torch.where(mask.unsqueeze(-1), neigh, neigh * 7 + 1)), before)
    assert not torch.equal(run(torch.where(mask.unsqueeze(-1), neigh * 1.1, neigh)), before)


def test_own_features_shape_the_gains_but_are_multiplied_by_none():
    # observe_time: k / K enters the attention of the agent's own token; the action stays the
    # sum of gains times states, so zero states give zero action whatever the feature.
    torch.manual_seed(5)
    model = make_model(
        group_spec("agents", 3, own_state=(1,), neighbour_states=(2, 1), neighbour_mask=(2,), own_features=(1,)),
        group_spec("agents", 3, param=(1,)),
        Composite({"agents": Composite({"action": Unbounded(shape=(3, 1))}, shape=(3,))}),
        group="agents",
        n_agents=3,
        zero_init_gains=False,
    )
    assert model.layout.name == "structured" and model.state_dim == 1

    def run(own, time):
        td = TensorDict(
            {("agents", "own_state"): own, ("agents", "neighbour_states"): torch.zeros(8, 3, 2, 1),
             ("agents", "neighbour_mask"): torch.zeros(8, 3, 2), ("agents", "own_features"): time},
            batch_size=(8,),
        )
        return model(td).get(model.out_key)

    own = torch.randn(8, 3, 1)
    early, late = run(own, torch.zeros(8, 3, 1)), run(own, torch.ones(8, 3, 1))
    assert not torch.equal(early, late)
    assert torch.equal(run(torch.zeros(8, 3, 1), torch.ones(8, 3, 1)), torch.zeros(8, 3, 1))


def test_isolated_agent_acts_from_its_own_token():
    torch.manual_seed(3)
    model = simple_tag_model(comm_radius=0.0)
    obs = random_observation(model, batch=(8,))
    out = act(model, obs)
    assert torch.isfinite(out).all()
    moved = obs.clone()
    moved[..., 2:4] += 0.5  # its own position is part of its own token
    assert not torch.equal(act(model, moved), out)


# ------------------------------------------------------------------ permutations and team size
def test_reordering_teammates_in_the_observation_leaves_the_action_unchanged():
    torch.manual_seed(4)
    model = simple_tag_model(n_adversaries=4, n_good=1, comm_radius=None)
    obs = random_observation(model, batch=(32,))
    start = 4 + 2 * 2  # the three other adversaries' relative positions follow the landmarks
    blocks = obs[..., start : start + 6].reshape(32, 4, 3, 2)
    swapped = obs.clone()
    swapped[..., start : start + 6] = blocks[..., [2, 0, 1], :].reshape(32, 4, 6)
    torch.testing.assert_close(act(model, swapped), act(model, obs), rtol=0, atol=1e-6)


def test_permuting_agents_permutes_actions_with_communication():
    torch.manual_seed(5)
    n = 5
    model = flat_model(n, token_layout="flat", position_slice=[0, 2], comm_radius=1.5)
    obs = torch.randn(16, n, 6)
    perm = torch.tensor([3, 0, 4, 1, 2])
    torch.testing.assert_close(act(model, obs[:, perm]), act(model, obs)[:, perm], rtol=0, atol=1e-6)


@pytest.mark.parametrize("out", ["param", "logits"])
def test_one_parameter_set_runs_on_3_and_15_agents(out):
    small = simple_tag_model(n_adversaries=3, n_good=3, out=out, comm_radius=1.0)
    large = simple_tag_model(n_adversaries=15, n_good=3, out=out, comm_radius=1.0)
    large.load_state_dict(small.state_dict(), strict=True)
    obs = random_observation(large, batch=(4,))
    actions = act(large, obs)
    assert actions.shape == (4, 15, small.output_features)
    assert torch.isfinite(actions).all()
    assert sum(p.numel() for p in small.parameters()) == sum(p.numel() for p in large.parameters())


def test_batched_forward_does_not_mix_environments():
    torch.manual_seed(6)
    model = simple_tag_model(comm_radius=0.8)
    obs = random_observation(model, batch=(3, 5))
    batched = act(model, obs)
    for i in range(3):
        for j in range(5):
            torch.testing.assert_close(act(model, obs[i, j]), batched[i, j], rtol=0, atol=1e-6)


# ------------------------------------------------------------------ BenchMARL's model contract
@pytest.mark.parametrize("share_params", [True, False])
@pytest.mark.parametrize("centralised", [True, False])
@pytest.mark.parametrize("input_has_agent_dim", [True, False])
@pytest.mark.parametrize("batch", [(), (2,), (3, 2)])
@pytest.mark.parametrize("layout", ["auto", "flat"])
def test_model_contract_shapes(share_params, centralised, input_has_agent_dim, batch, layout):
    n_agents, obs = 3, 16
    if input_has_agent_dim:
        input_spec = group_spec("adversary", n_agents, observation=(obs,))
    else:
        input_spec = Composite({"state": Unbounded(shape=(obs,))})
    has_agent_out = not (share_params and centralised)
    out_shape = (n_agents, 4) if has_agent_out else (4,)
    output_spec = (
        group_spec("adversary", n_agents, logits=(4,))
        if has_agent_out
        else Composite({"logits": Unbounded(shape=(4,))})
    )
    build = lambda: make_model(  # noqa: E731
        input_spec,
        output_spec,
        action_spec(3, 1),
        centralised=centralised,
        share_params=share_params,
        input_has_agent_dim=input_has_agent_dim,
        token_layout=layout,
    )
    if not input_has_agent_dim and not centralised:
        with pytest.raises(ValueError, match="centralised"):  # BenchMARL's own rule
            build()
        return
    model = build()
    td = input_spec.rand(batch)
    out = model(td).get(model.out_key)
    assert out.shape == (*batch, *out_shape)
    assert torch.isfinite(out).all()
    assert model.stochastic  # an actor writing 2 x action_dim "logits": loc and scale


def test_critic_outputs_a_gain_form_value():
    critic = make_model(
        group_spec("adversary", 3, observation=(16,)),
        Composite({"state_value": Unbounded(shape=(1,))}),
        action_spec(3, 1),
        centralised=True,
        is_critic=True,
    )
    assert not critic.stochastic and critic.scale_net is None
    obs = torch.randn(5, 3, 16)
    value = critic(TensorDict({critic.in_keys[0]: obs}, batch_size=(5,))).get(critic.out_key)
    assert value.shape == (5, 1)


def test_stochastic_actor_scale_head_is_separate_and_local():
    model = simple_tag_model(out="logits", comm_radius=0.6)
    assert model.stochastic and model.scale_net is not None
    obs = random_observation(model, batch=(10,))
    out = act(model, obs)
    loc, scale = out.chunk(2, dim=-1)
    # Changing the scale head's parameters moves the scale only: the mean is the gain form.
    with torch.no_grad():
        for p in model.scale_net.parameters():
            p.add_(0.5)
    loc2, scale2 = act(model, obs).chunk(2, dim=-1)
    assert torch.equal(loc2, loc) and not torch.equal(scale2, scale)


def test_fixed_scale_outputs_zero_scale_logits_and_the_same_gain_form():
    torch.manual_seed(3)
    learned = simple_tag_model(out="logits", comm_radius=0.6)
    torch.manual_seed(3)
    fixed = simple_tag_model(out="logits", comm_radius=0.6, learn_scale=False)
    assert fixed.scale_net is None and not any("scale_net" in name for name, _ in fixed.named_parameters())
    obs = random_observation(fixed, batch=(10,))
    loc, scale = act(fixed, obs).chunk(2, dim=-1)
    assert torch.equal(scale, torch.zeros_like(loc)), "0 before the scale mapping: its bias"
    assert torch.equal(loc, act(learned, obs).chunk(2, dim=-1)[0]), "the mean is the same gain form"


def test_action_is_the_sum_of_gain_blocks_times_neighbour_states():
    """eq:final_action by hand: with the gains read out of the network, sum_p k^{l,p} x^p."""
    torch.manual_seed(7)
    model = simple_tag_model(comm_radius=0.9)
    obs = random_observation(model, batch=(6,))
    inputs = {"observation": obs}
    tokens = model._neighbour_tokens(inputs)
    neighbours = tokens.distance <= 0.9
    features = torch.where(neighbours.unsqueeze(-1), tokens.features, 0.0)
    gains = model.gain_net(features, neighbours).unflatten(-1, (2, 4))
    expected = torch.zeros(6, 3, 2)
    for b in range(6):
        for agent in range(3):
            for p in range(tokens.state.shape[-2]):
                if neighbours[b, agent, p]:
                    expected[b, agent] += gains[b, agent, p] @ tokens.state[b, agent, p]
    torch.testing.assert_close(act(model, obs), expected, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------ construction errors
def test_layout_that_does_not_add_up_names_sizes():
    with pytest.raises(ValueError, match="observation has size 15"):
        make_model(
            group_spec("adversary", 3, observation=(15,)),
            group_spec("adversary", 3, param=(2,)),
            action_spec(3, 1),
            token_layout="simple_tag",
        )


def test_finite_radius_without_positions_is_an_error():
    with pytest.raises(ValueError, match="position_slice"):
        flat_model(3, token_layout="flat", comm_radius=1.0)


def test_auto_layout_choice():
    assert simple_tag_model().layout.name == "simple_tag"
    assert simple_tag_model(group="agent").layout.name == "simple_tag"
    generic = flat_model(3, obs_size=11)
    assert generic.layout.name == "flat"
    assert generic.comm_radius is None or math.isinf(generic.comm_radius)  # no radius: every token a neighbour


@pytest.mark.parametrize("group", ["pursuer", "evader"])
def test_pursuit_evasion_hidden_agents_are_invisible(group):
    torch.manual_seed(8)
    model = pursuit_evasion_model(group=group, comm_radius=None)
    assert model.layout.name == "pursuit_evasion"
    obs = random_observation(model, batch=(64,))
    first_other = 4 + 2 * 2
    flags = obs[..., first_other + 4 :: 5]
    obs[..., first_other + 4 :: 5] = (flags > 0).float()
    before = act(model, obs)
    perturbed = obs.clone()
    for j in range(5):
        block = slice(first_other + 5 * j, first_other + 5 * j + 4)
        hidden = obs[..., first_other + 5 * j + 4 : first_other + 5 * j + 5] < 0.5
        perturbed[..., block] = torch.where(hidden, obs[..., block] * 3 - 1, obs[..., block])
    assert torch.equal(act(model, perturbed), before)
    revealed = obs.clone()
    revealed[..., first_other + 4] = 1 - obs[..., first_other + 4]  # flip one agent's visibility
    assert not torch.equal(act(model, revealed), before)


def test_default_initial_gains_are_zero():
    model = simple_tag_model(out="logits", zero_init_gains=True)
    loc, scale = act(model, random_observation(model, batch=(4,))).chunk(2, dim=-1)
    assert torch.equal(loc, torch.zeros_like(loc)) and (scale != 0).any()
    loc.sum().backward()
    assert model.gain_net.layers[-1].output.weight.grad.abs().sum() > 0  # and they can learn


def test_neighbour_rows_compute_the_same_gains_and_gradients_as_every_token():
    torch.manual_seed(10)
    model = simple_tag_model(out="logits", comm_radius=0.8)
    features, state, keep = masked_neighbours(
        model._neighbour_tokens({"observation": random_observation(model, batch=(64,))}), model.comm_radius
    )
    neighbours = keep.squeeze(-1)
    assert 0 < neighbours.float().mean() < 1  # some tokens are left out
    results = []
    for packed in (True, False):
        model.zero_grad()
        model.gain_net.shared = packed  # False: every token's row, layer by layer
        gains = model.gain_net(features, neighbours)
        gains = torch.where(keep, gains, 0.0)
        gains.square().sum().backward()
        results.append((gains, [p.grad.clone() for p in model.gain_net.parameters()]))
    (packed_gains, packed_grads), (every_gains, every_grads) = results
    assert torch.equal(packed_gains, every_gains)
    for a, b in zip(packed_grads, every_grads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)  # the weight gradients sum rows in another order


def test_gain_layer_width_sets_the_last_attention_and_keeps_the_gain_block():
    """gain_layer_width widens the last layer's queries, keys and values only; D_W still maps
    them to one U x X block per token, and the gains still start at zero."""
    torch.manual_seed(0)
    narrow = simple_tag_model(comm_radius=0.7)
    wide = simple_tag_model(comm_radius=0.7, gain_layer_width=16, zero_init_gains=True)
    narrow_last, wide_last = narrow.gain_net.layers[-1], wide.gain_net.layers[-1]
    block = narrow.action_features * narrow.state_dim
    assert narrow_last.output.weight.shape[-2:] == (block, block)
    assert narrow_last.query_key_value.weight.shape[-1] == 3 * block
    assert wide_last.query_key_value.weight.shape[-1] == 3 * 16
    assert wide_last.output.weight.shape[-2:] == (16, block)
    assert [layer.output.weight.shape for layer in wide.gain_net.layers[:-1]] == [
        layer.output.weight.shape for layer in narrow.gain_net.layers[:-1]
    ]
    obs = random_observation(wide, batch=(8,))
    assert torch.equal(act(wide, obs), torch.zeros_like(act(wide, obs)))


def test_gain_layer_width_none_is_the_width_of_the_gain_block():
    """None builds the model an explicit U X width builds, draw for draw: the default keeps
    every committed policy's architecture and initialisation."""
    torch.manual_seed(3)
    default = simple_tag_model(comm_radius=0.7)
    block = default.action_features * default.state_dim
    torch.manual_seed(3)
    explicit = simple_tag_model(comm_radius=0.7, gain_layer_width=block)
    assert default.state_dict().keys() == explicit.state_dict().keys()
    assert all(torch.equal(default.state_dict()[k], explicit.state_dict()[k]) for k in default.state_dict())
