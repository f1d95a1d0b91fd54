"""The perimeter-defence game: teams and groups, the observation on hand-placed agents, breach,
interception and detection events, locality, the robustness options, the attention_gain layout
and one tiny MAPPO iteration per architecture."""

from pathlib import Path

import pytest
import torch
import vmas
import yaml
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.models.tokens import PerimeterDefenceLayout
from benchmarl_gaingain.plugin import register
from benchmarl_gaingain.tasks.perimeter_defence import (
    PerimeterDefenceScenario,
    ROLE_DEFAULTS,
    teammate_flag_indices,
)
from test_plugin import run_and_assert_every_group_trained, tiny_experiment_config

register()
CONF = Path(__file__).resolve().parents[1] / "conf"
TWO_TEAMS = {"attacker": {"n_agents": 2}, "defender": {"n_agents": 1}}
SIX_TEAMS = {
    "attacker": {"n_agents": 2},
    "attacker_fast": {"n_agents": 1, "max_speed": 1.2},
    "defender": {"n_agents": 2},
    "patroller": {"n_agents": 1},
    "scout": {"n_agents": 1},
    "scout_far": {"n_agents": 1, "sensing_radius": 2.0},
}
# One agent per role; world order attacker_0, defender_0, patroller_0, scout_0.
ONE_EACH = {"attacker": {"n_agents": 1}, "defender": {"n_agents": 1}, "patroller": {"n_agents": 1}, "scout": {"n_agents": 1}}


def make(teams=ONE_EACH, num_envs=1, seed=0, **options):
    return vmas.make_env(scenario=PerimeterDefenceScenario(), num_envs=num_envs, seed=seed, teams=teams, **options)


def agent(env, name):
    return next(a for a in env.world.agents if a.name == name)


def place(env, positions):
    """Every named agent at its (x, y) in all envs, at rest; the others spread along the bottom edge."""
    for k, entity in enumerate(env.world.agents):
        pos = positions.get(entity.name, (-2.9 + 0.5 * k, -2.9))
        entity.set_pos(torch.tensor([pos] * env.num_envs, dtype=torch.float32), batch_index=None)
        entity.set_vel(torch.zeros(env.num_envs, 2), batch_index=None)
    env.scenario._view = None


def step_still(env):
    """One step with zero actions: nobody moves, so the events are those of the placed agents."""
    return env.step([torch.zeros(env.num_envs, 2) for _ in env.agents])


def observation(env, name):
    return env.scenario.observation(agent(env, name))


def blocks(env, name):
    return observation(env, name)[:, 4:].unflatten(-1, (-1, 5))  # [B, other agents, 5]


@pytest.mark.parametrize("teams", [TWO_TEAMS, None, SIX_TEAMS], ids=["2 teams", "4 teams", "6 teams"])
def test_batched_reset_and_step_shapes_and_groups(teams):
    task = task_config_registry["gaingain/perimeter_defence"].get_from_yaml()
    if teams is not None:
        task.config["teams"] = teams
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    group_map = task.group_map(env)
    expected_teams = list(teams) if teams else ["attacker", "defender", "patroller", "scout"]
    assert list(group_map) == expected_teams
    n_agents = sum(len(names) for names in group_map.values())
    rollout = env.rollout(4)
    assert rollout.batch_size == (3, 4)
    for group, names in group_map.items():
        assert group_map[group] == [f"{group}_{i}" for i in range(len(names))]
        assert rollout[group, "observation"].shape == (3, 4, len(names), 4 + 5 * (n_agents - 1))
        assert rollout["next", group, "reward"].shape == (3, 4, len(names), 1)
        for key in ("breaches", "interceptions", "detections", "active"):
            assert rollout["next", group, "info", key].shape == (3, 4, len(names), 1)
        # one team reward, shared by the team's members
        reward = rollout["next", group, "reward"]
        assert torch.equal(reward, reward[..., :1, :].expand_as(reward))


def test_yaml_repeats_the_role_defaults():
    config = yaml.safe_load((CONF / "task" / "gaingain" / "perimeter_defence.yaml").read_text())
    for team, options in config["teams"].items():
        default = ROLE_DEFAULTS[team].__dict__
        assert {k: tuple(v) if isinstance(v, list) else v for k, v in options.items()} == default


@pytest.mark.parametrize(
    "teams, message",
    [
        ({"attacker": {}}, "expected 2 to 6 teams"),
        ({f"attacker_{i}": {} for i in range(6)} | {"defender": {}}, "expected 2 to 6 teams"),
        ({"attacker": {}, "scout": {}}, "at least one attacker and one defender"),
        ({"attacker": {}, "goalie": {}}, "team 'goalie': a team name must be a role"),
        ({"attacker": {"n_agents": 0}, "defender": {}}, "n_agents=0"),
        ({"attacker": {"speed": 1.0}, "defender": {}}, r"unknown options \['speed'\]"),
        ({"attacker": {"spawn_radius": [0.3, 1.0]}, "defender": {}}, "starts inside the protected disc"),
    ],
)
def test_bad_teams_are_named(teams, message):
    with pytest.raises(ValueError, match=message):
        make(teams)


def test_observation_layout_on_a_hand_placed_configuration():
    env = make()
    env.reset()
    place(env, {"defender_0": (0.6, 0.0), "attacker_0": (1.2, 0.8), "patroller_0": (1.4, 0.0), "scout_0": (2.5, 2.5)})
    agent(env, "attacker_0").set_vel(torch.tensor([[-0.5, 0.25]]), batch_index=None)
    env.scenario._view = None
    obs = observation(env, "defender_0")[0]
    expected = torch.tensor(
        [0.0, 0.0, 0.6, 0.0,  # own vel, own pos
         0.6, 0.8, -0.5, 0.25, 1.0,  # attacker_0 at exactly 1 m: observed, with its velocity
         0.8, 0.0, 0.0, 0.0, 1.0,  # patroller_0
         0.0, 0.0, 0.0, 0.0, 0.0]  # scout_0, 3 m away
    )
    torch.testing.assert_close(obs, expected)


def test_a_breach_is_counted_rewarded_and_the_attacker_respawns():
    env = make(TWO_TEAMS, num_envs=2)
    env.reset()
    place(env, {"attacker_0": (0.3, -0.3), "attacker_1": (0.0, 0.6), "defender_0": (-2.0, 2.0)})
    _, rewards, _, infos = step_still(env)
    torch.testing.assert_close(infos[0]["breaches"], torch.ones(2))  # |p| = 0.42 <= 0.5
    torch.testing.assert_close(infos[1]["breaches"], torch.zeros(2))  # 0.6 m: outside
    assert (torch.linalg.vector_norm(agent(env, "attacker_0").state.pos, dim=-1) >= ROLE_DEFAULTS["attacker"].spawn_radius[0] - 1e-6).all()
    torch.testing.assert_close(agent(env, "attacker_1").state.pos, torch.tensor([[0.0, 0.6]] * 2))
    spec_a, spec_d = ROLE_DEFAULTS["attacker"], ROLE_DEFAULTS["defender"]
    # breach reward minus distance shaping (attacker_1 0.1 m out; attacker_0 respawned far out)
    assert (rewards[0] < spec_a.breach_reward).all() and (rewards[0] > spec_a.breach_reward - 1.0).all()
    assert (rewards[2] < spec_d.breach_reward).all() and (rewards[2] > spec_d.breach_reward - 1.0).all()


def test_an_interception_credits_every_defence_agent_in_capture_range():
    env = make()
    env.reset()
    place(env, {"attacker_0": (1.5, 0.0), "defender_0": (1.6, 0.0), "patroller_0": (1.5, -0.15), "scout_0": (1.5, 0.1)})
    _, rewards, _, infos = step_still(env)
    assert infos[0]["interceptions"].item() == 1.0 and infos[0]["breaches"].item() == 0.0
    assert infos[1]["interceptions"].item() == 1.0  # defender at 0.1 m
    assert infos[2]["interceptions"].item() == 1.0  # patroller at exactly the capture radius
    assert infos[3]["interceptions"].item() == 0.0  # scouts detect, never intercept
    assert rewards[1].item() > ROLE_DEFAULTS["defender"].interception_reward - 1.0
    assert rewards[0].item() < ROLE_DEFAULTS["attacker"].interception_reward + 0.1


def test_a_detected_attacker_is_reported_to_every_defence_agent():
    env = make()
    env.reset()
    place(env, {"attacker_0": (2.5, 0.0), "scout_0": (1.2, 0.0), "defender_0": (0.0, 0.6), "patroller_0": (-1.5, 0.0)})
    _, _, _, infos = step_still(env)
    assert infos[0]["detections"].item() == 1.0 and infos[3]["detections"].item() == 1.0  # 1.3 m <= 1.5 m
    for defence in ("defender_0", "patroller_0"):  # 2.6 m and 4 m away, beyond their 1 m
        assert blocks(env, defence)[0, 0, 4].item() == 1.0
    torch.testing.assert_close(blocks(env, "defender_0")[0, 0, :2], torch.tensor([2.5, -0.6]))
    # the attacker sees neither the defender nor the scout (1.3 m > its 1 m)
    assert blocks(env, "attacker_0")[0, :, 4].sum().item() == 0.0
    place(env, {"attacker_0": (2.5, 0.0), "scout_0": (0.9, 0.0), "defender_0": (0.0, 0.6)})
    _, _, _, infos = step_still(env)
    assert infos[0]["detections"].item() == 0.0 and blocks(env, "defender_0")[0, 0, 4].item() == 0.0


def test_a_report_needs_an_up_link_to_the_detecting_scout():
    env = make()
    env.reset()
    place(env, {"attacker_0": (2.5, 0.0), "scout_0": (1.2, 0.0), "defender_0": (0.0, 0.6), "patroller_0": (-1.5, 0.0)})
    index = {a.name: k for k, a in enumerate(env.world.agents)}
    scout, defender = index["scout_0"], index["defender_0"]
    env.scenario.disruptions.link_up[:, scout, defender] = False
    env.scenario.disruptions.link_up[:, defender, scout] = False
    env.scenario._view = None
    assert blocks(env, "defender_0")[0, 0].abs().sum().item() == 0.0  # the report is lost
    assert blocks(env, "patroller_0")[0, 0, 4].item() == 1.0  # its link to the scout is up


def test_moving_a_non_neighbour_leaves_the_observation_unchanged():
    env = make(SIX_TEAMS, num_envs=2)
    env.reset()
    near = {"defender_0": (0.7, 0.0), "attacker_0": (1.2, 0.3), "scout_0": (-2.5, 2.5), "scout_far_0": (-2.5, -2.5)}
    place(env, {**near, "attacker_1": (2.0, 0.5)})  # 1.34 m from defender_0, no scout near
    before = observation(env, "defender_0")
    place(env, {**near, "attacker_1": (2.9, -2.9)})
    torch.testing.assert_close(observation(env, "defender_0"), before, rtol=0, atol=0)
    place(env, {**near, "attacker_1": (1.5, 0.5)})  # a neighbour now (0.94 m): it shows
    assert not torch.equal(observation(env, "defender_0"), before)


def test_link_failure_one_hides_every_agent_and_zero_changes_nothing():
    teams = {"attacker": {"n_agents": 3}, "defender": {"n_agents": 3}, "scout": {"n_agents": 1}}
    hidden = make(teams, num_envs=4, link_failure_probability=1.0)
    hidden.reset()
    place(hidden, {"attacker_0": (1.0, 0.0), "attacker_1": (1.2, 0.0), "defender_0": (0.8, 0.0), "scout_0": (1.1, 0.1)})
    _, _, _, infos = step_still(hidden)
    for a in hidden.world.agents:
        assert torch.equal(observation(hidden, a.name)[:, 4:], torch.zeros(4, 5 * 6))
    assert sum(info["detections"].sum() for info in infos) == 0  # scouts detect over their links

    generator = torch.Generator().manual_seed(0)
    actions = [[2 * torch.rand(4, 2, generator=generator) - 1 for _ in range(7)] for _ in range(15)]

    def play(**options):  # one env at a time: VMAS envs share one random stream, seeded at construction
        env = make(teams, num_envs=4, seed=3, **options)
        observations = [env.reset()] + [env.step(step_actions)[0] for step_actions in actions]
        return torch.stack([torch.stack(obs) for obs in observations])

    assert torch.equal(play(), play(link_failure_probability=0.0))
    assert not torch.equal(play(), play(link_failure_probability=0.5))


def test_team_changes_take_agents_out_of_play():
    teams = {"attacker": {"n_agents": 2}, "defender": {"n_agents": 3}}
    env = make(teams, num_envs=2, team_changes={"defender": [[0, 3], [2, 1]]})
    env.reset()
    place(env, {"attacker_0": (1.5, 0.0), "attacker_1": (-1.5, 0.0), "defender_0": (0.8, 0.0),
                "defender_1": (1.3, 0.0), "defender_2": (-1.5, 0.1)})
    env.scenario.disruptions.reset(None)  # the hand-placed positions are the reset spawns
    assert blocks(env, "attacker_0")[0, 2, 4].item() == 1.0  # defender_1 observed at step 0
    moves = [torch.ones(2, 2) * 0.1 for _ in env.agents]
    env.step(moves)
    _, _, _, infos = env.step(moves)  # step 2: only defender_0 in play
    assert [info["active"][0].item() for info in infos] == [1.0, 1.0, 1.0, 0.0, 0.0]
    for name in ("attacker_0", "attacker_1", "defender_0"):
        assert blocks(env, name)[:, -2:, :].abs().sum().item() == 0.0  # defender_1, defender_2 hidden
    parked = agent(env, "defender_2").state.pos.clone()
    assert (torch.linalg.vector_norm(parked, dim=-1) > 3.0).all()  # outside the arena
    place(env, {"attacker_0": (1.5, 0.0), "attacker_1": (-1.5, 0.0), "defender_0": (0.8, 0.0)})
    agent(env, "defender_2").set_pos(parked, batch_index=None)
    agent(env, "attacker_1").set_pos(parked + torch.tensor([0.05, 0.0]), batch_index=None)
    _, _, _, infos = env.step(moves)
    assert torch.equal(agent(env, "defender_2").state.pos, parked)  # does not move
    assert infos[1]["interceptions"].sum() == 0 and infos[4]["interceptions"].sum() == 0


def test_teammate_flag_indices_point_at_the_teammates_flags():
    env = make(SIX_TEAMS)
    env.reset()
    place(env, {"defender_0": (0.5, 0.0), "defender_1": (0.7, 0.2)})
    indices = teammate_flag_indices({"teams": SIX_TEAMS}, "defender")
    assert observation(env, "defender_0")[0, indices].tolist() == [1.0]
    assert observation(env, "defender_1")[0, indices].tolist() == [1.0]
    assert observation(env, "defender_0")[0, 4:].unflatten(-1, (-1, 5))[:, 4].sum().item() == 1.0


def test_layout_types_follow_the_team_order_and_roles():
    groups = {"scout": 1, "attacker": 2, "defender": 2, "attacker_fast": 1}
    layout = PerimeterDefenceLayout(4 + 5 * 5, "defender", groups)
    types = [PerimeterDefenceLayout.TYPES[i] for i in layout.type_codes.argmax(-1).tolist()]
    assert types == ["self", "scout", "attacker", "attacker", "teammate", "attacker"]
    with pytest.raises(ValueError, match="expected 4 \\+ 5\\*5"):
        PerimeterDefenceLayout(30, "defender", groups)


def tiny_experiment(tmp_path, model_config, teams=None):
    task = task_config_registry["gaingain/perimeter_defence"].get_from_yaml()
    task.config["max_steps"] = 20
    if teams is not None:
        task.config["teams"] = teams
    tmp_path.mkdir(parents=True, exist_ok=True)
    return Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model_config,
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=tiny_experiment_config(tmp_path),
    )


def test_attention_gain_is_strictly_local(tmp_path):
    """A block with flag 0 cannot reach the action, whatever its entries; an observed one does.
    A 2-team game: ``auto`` picks the perimeter layout for any teams named by their roles."""
    model = AttentionGainConfig.get_from_yaml()
    model.zero_init_gains = False  # random gains, not u = 0
    policy = tiny_experiment(tmp_path, model, teams=TWO_TEAMS).group_policies["defender"]
    assert [m.layout.name for m in policy.modules() if hasattr(m, "layout")] == ["perimeter_defence"]
    obs = torch.zeros(5, 1, 4 + 5 * 2)
    obs[..., 2:4] = torch.tensor([0.7, 0.0])
    obs[..., 4:9] = torch.tensor([0.5, 0.1, -0.3, 0.0, 1.0])  # attacker_0 observed
    hidden, seen = obs.clone(), obs.clone()
    hidden[..., 9:13] = torch.randn(5, 1, 4)  # attacker_1's entries, flag 0
    seen[..., 4:8] = torch.randn(5, 1, 4)

    def action(o):
        td = TensorDict({"defender": TensorDict({"observation": o}, batch_size=[5, 1])}, batch_size=[5])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            return policy(td)["defender", "action"]

    assert torch.equal(action(obs), action(hidden))
    assert not torch.equal(action(obs), action(seen))


@pytest.mark.parametrize("architecture", ["attention_gain", "radius_gnn", "mlp_3x256"])
def test_one_mappo_iteration_trains_every_team(tmp_path, architecture):
    if architecture == "attention_gain":
        model = AttentionGainConfig.get_from_yaml()  # auto picks the perimeter layout for the default teams
    elif architecture == "radius_gnn":
        model = RadiusGnnConfig.get_from_yaml()
    else:
        model = MlpConfig.get_from_yaml(str(CONF / "model" / "layers" / "mlp_3x256.yaml"))
    experiment = tiny_experiment(tmp_path, model)
    if architecture == "attention_gain":
        models = [m for m in experiment.group_policies["scout"].modules() if hasattr(m, "layout")]
        assert [m.layout.name for m in models] == ["perimeter_defence"]
    run_and_assert_every_group_trained(experiment)  # every team has its own, trained parameters
