"""BenchMARL's Model contract for attention_gain: every way BenchMARL builds a model (also with
``action_spec=None``), the auto layout decided alike for every team, and config fields that
refuse bad values by name. (CI also runs BenchMARL's own test_models.py on our models:
.ci/benchmarl_model_tests.)"""

import dataclasses

import pytest
import torch
from benchmarl.models.common import output_has_agent_dim
from torchrl.data import Composite, Unbounded

from benchmarl.algorithms import MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.attention_gain import YAML_PATH
from gain_specs import group_spec, make_model, simple_tag_obs_size

N_AGENTS = 3


def specs(input_has_agent_dim: bool, centralised: bool, share_params: bool):
    """Inputs and outputs shaped as BenchMARL shapes them for these flags."""
    shapes = {"observation": (2,), "other": (3,)}
    if input_has_agent_dim:
        inputs = group_spec("agents", N_AGENTS, **shapes)
    else:
        inputs = Composite({name: Unbounded(shape=shape) for name, shape in shapes.items()})
    if output_has_agent_dim(share_params=share_params, centralised=centralised):
        outputs = group_spec("agents", N_AGENTS, out=(4,))
    else:
        outputs = Composite({"out": Unbounded(shape=(4,))})
    return inputs, outputs


@pytest.mark.parametrize("batch", [(), (2,), (3, 2)])
@pytest.mark.parametrize("share_params", [True, False])
@pytest.mark.parametrize("centralised", [True, False])
@pytest.mark.parametrize("input_has_agent_dim", [True, False])
def test_every_benchmarl_combination_without_an_action_spec(input_has_agent_dim, centralised, share_params, batch):
    inputs, outputs = specs(input_has_agent_dim, centralised, share_params)
    build = lambda: make_model(  # noqa: E731
        inputs, outputs, None, group="agents", n_agents=N_AGENTS, centralised=centralised,
        share_params=share_params, input_has_agent_dim=input_has_agent_dim, is_critic=centralised,
    )
    if not input_has_agent_dim and not centralised:
        with pytest.raises(ValueError, match="centralised"):  # BenchMARL's own rule: a global input is centralised
            build()
        return
    model = build()
    assert model.layout.name == "flat" and not model.stochastic
    out = model(inputs.rand().expand(batch))
    assert outputs.expand(batch).is_in(out)
    twin = build()
    model.share_params_with(twin)
    assert all(torch.equal(a, b) for a, b in zip(model.parameters(), twin.parameters()))


def test_entity_layout_named_without_an_action_spec_is_an_error():
    size = simple_tag_obs_size("adversary", 3, 1, 2)
    with pytest.raises(ValueError, match="action_spec=None; pass BenchMARL's action spec or use token_layout='flat'"):
        make_model(group_spec("adversary", 3, observation=(size,)), group_spec("adversary", 3, out=(2,)),
                   None, token_layout="simple_tag")


def test_auto_refuses_a_layout_that_one_team_does_not_fit(tmp_path):
    """VMAS simple_push has simple_tag's groups (adversary, agent); its adversary's 8 numbers fit
    simple_tag's layout by chance, its agent's 19 do not. No team may then get a layout the other
    did not: the experiment stops with an error that names the way out."""
    config = ExperimentConfig.get_from_yaml()
    config.loggers, config.save_folder = [], str(tmp_path)
    with pytest.raises(ValueError, match="picked 'simple_tag' from the groups \\['adversary', 'agent'\\].*group 'agent' does not fit.*token_layout='flat'"):
        Experiment(task=VmasTask.SIMPLE_PUSH.get_from_yaml(), algorithm_config=MappoConfig.get_from_yaml(),
                   model_config=AttentionGainConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                   seed=0, config=config)
    flat = AttentionGainConfig.get_from_yaml()
    flat.token_layout = "flat"
    experiment = Experiment(task=VmasTask.SIMPLE_PUSH.get_from_yaml(), algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=flat, critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=config)
    assert {policy[0].module[0].layout.name for policy in experiment.group_policies.values()} == {"flat"}


@pytest.mark.parametrize(
    "field, value, expected",
    [
        ("zero_init_gains", "maybe", "zero_init_gains='maybe': expected true or false"),
        ("zero_init_gains", "no", "zero_init_gains='no': expected true or false"),
        ("learn_scale", 0, "learn_scale=0: expected true or false"),
        ("gain_layer_width", 0, "gain_layer_width=0: expected a positive int or None"),
        ("gain_layer_width", 8.0, "gain_layer_width=8.0: expected a positive int or None"),
        ("comm_radius", True, "comm_radius=True: expected a distance >= 0"),
        ("comm_radius", "abc", "comm_radius='abc': expected a distance >= 0"),
        ("comm_radius", -1.0, "comm_radius=-1.0: expected a distance >= 0"),
        ("num_cells", [], "num_cells=\\[\\]: expected a non-empty list of positive ints"),
        ("num_cells", [64, 0], "num_cells=\\[64, 0\\]: expected a non-empty list of positive ints"),
        ("num_cells", "64", "num_cells='64'"),
        ("token_layout", "tag", "token_layout='tag': expected one of"),
        ("position_slice", [2.5, 4], "position_slice=\\[2.5, 4\\]: expected \\[start, stop\\) ints"),
        ("position_slice", [2, 1], "position_slice=\\[2, 1\\]: expected \\[start, stop\\) ints with 0 <= start < stop"),
        ("beta_class", "torch.nn.Tanh", "beta_class='torch.nn.Tanh': expected a torch.nn.Module class"),
        ("chi_class", torch.nn.Linear, "chi_class=torch.nn.modules.linear.Linear cannot be built without arguments"),
    ],
)
def test_bad_config_values_are_refused_by_name(field, value, expected):
    with pytest.raises(ValueError, match=f"AttentionGainConfig.{expected}"):
        dataclasses.replace(AttentionGainConfig.get_from_yaml(), **{field: value})


def test_yaml_naming_a_missing_class_names_the_file_and_field(tmp_path):
    text = YAML_PATH.read_text()
    path = tmp_path / "attention_gain.yaml"
    path.write_text(text.replace("beta_class: benchmarl_gaingain.models.activations.Tanh", "beta_class: torch.nn.Nope"))
    with pytest.raises(ValueError, match=f"{path}: beta_class='torch.nn.Nope' does not name an importable class"):
        AttentionGainConfig.get_from_yaml(str(path))
