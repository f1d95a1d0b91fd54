"""Spec builders shared by the model tests: BenchMARL-shaped inputs without an environment."""

import torch
from torchrl.data import Bounded, Composite, Unbounded

from benchmarl_gaingain.models import AttentionGainConfig


def simple_tag_obs_size(group: str, n_adversaries: int, n_good: int, n_landmarks: int) -> int:
    others = n_adversaries + n_good - 1
    good_velocities = n_good - (group == "agent")
    return 4 + 2 * n_landmarks + 2 * others + 2 * good_velocities


def action_spec(n_adversaries: int, n_good: int, action_dim: int = 2) -> Composite:
    return Composite(
        {
            group: Composite({"action": Bounded(-1.0, 1.0, shape=(n, action_dim))}, shape=(n,))
            for group, n in (("adversary", n_adversaries), ("agent", n_good))
        }
    )


def group_spec(group: str, n_agents: int, **leaves) -> Composite:
    return Composite(
        {group: Composite({k: Unbounded(shape=(n_agents, *s)) for k, s in leaves.items()}, shape=(n_agents,))}
    )


def make_model(
    input_spec,
    output_spec,
    actions,
    group="adversary",
    n_agents=3,
    centralised=False,
    share_params=True,
    input_has_agent_dim=True,
    is_critic=False,
    **config,
):
    cfg = AttentionGainConfig.get_from_yaml()
    # Behaviour tests need gains that depend on the tokens, not the all-zero initial gains.
    cfg.zero_init_gains = False
    for key, value in config.items():
        setattr(cfg, key, value)
    cfg.__post_init__()
    cfg.is_critic = is_critic
    return cfg.get_model(
        input_spec=input_spec,
        output_spec=output_spec,
        agent_group=group,
        input_has_agent_dim=input_has_agent_dim,
        n_agents=n_agents,
        centralised=centralised,
        share_params=share_params,
        device="cpu",
        action_spec=actions,
    )


def simple_tag_model(group="adversary", n_adversaries=3, n_good=1, n_landmarks=2, out="param", **config):
    n_agents = n_adversaries if group == "adversary" else n_good
    obs = simple_tag_obs_size(group, n_adversaries, n_good, n_landmarks)
    out_features = 4 if out == "logits" else 2
    model = make_model(
        group_spec(group, n_agents, observation=(obs,)),
        group_spec(group, n_agents, **{out: (out_features,)}),
        action_spec(n_adversaries, n_good),
        group=group,
        n_agents=n_agents,
        **config,
    )
    return model


def random_observation(model, batch=(), scale=1.0, generator=None):
    shape = model.input_spec[model.in_keys[0]].shape
    return torch.randn(*batch, *shape, generator=generator) * scale


def flat_model(n_agents, obs_size=6, **config):
    """A model for a generic one-group task ("agents") with flat observations."""
    actions = Composite({"agents": Composite({"action": Unbounded(shape=(n_agents, 2))}, shape=(n_agents,))})
    return make_model(
        group_spec("agents", n_agents, observation=(obs_size,)),
        group_spec("agents", n_agents, param=(2,)),
        actions,
        group="agents",
        n_agents=n_agents,
        **config,
    )


def pursuit_evasion_model(group="pursuer", n_pursuers=3, n_evaders=3, n_obstacles=2, **config):
    n_agents = n_pursuers if group == "pursuer" else n_evaders
    obs = 4 + 2 * n_obstacles + 5 * (n_pursuers + n_evaders - 1)
    actions = Composite(
        {
            g: Composite({"action": Bounded(-1.0, 1.0, shape=(n, 2))}, shape=(n,))
            for g, n in (("pursuer", n_pursuers), ("evader", n_evaders))
        }
    )
    return make_model(
        group_spec(group, n_agents, observation=(obs,)),
        group_spec(group, n_agents, param=(2,)),
        actions,
        group=group,
        n_agents=n_agents,
        **config,
    )
