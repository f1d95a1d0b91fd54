"""The bounded exploration scale: BenchMARL's starting value, its bounds, and its registration."""

import subprocess
import sys

import pytest
import torch
from tensordict.nn import NormalParamExtractor
from tensordict.nn.utils import mappings

from benchmarl_gaingain import scale_mappings
from benchmarl_gaingain.scale_mappings import BoundedScale, register_scale_mappings, SCALE_MAPPINGS
from test_plugin import run_benchmarl

NAME = "bounded_sigmoid_1.0_2.0"


def test_starts_where_benchmarls_default_starts_and_stays_within_its_bounds():
    bounded = SCALE_MAPPINGS[NAME]
    zero = torch.zeros(1)
    assert bounded(zero).item() == pytest.approx(mappings("biased_softplus_1.0")(zero).item(), abs=1e-6)
    x = torch.linspace(-60, 60, 10_001, requires_grad=True)
    scale = bounded(x)
    assert scale.min() >= 0.01 and scale.max() <= 2.0
    assert scale[0].item() == pytest.approx(0.01) and scale[-1].item() == pytest.approx(2.0)
    assert (scale[1:] >= scale[:-1]).all()
    scale.sum().backward()
    assert (x.grad[4_000:6_001] > 0).all()  # a gradient either way around the starting value


def test_the_name_reaches_benchmarls_normal_extractor():
    extractor = NormalParamExtractor(scale_mapping=NAME)
    # two locs, then a huge scale output and a zero one
    loc, scale = extractor(torch.tensor([0.3, -0.1, 1e4, 0.0]))
    assert loc.tolist() == pytest.approx([0.3, -0.1]) and scale.tolist() == pytest.approx([2.0, 1.0])
    assert mappings(NAME) is SCALE_MAPPINGS[NAME]


def test_registration_is_idempotent_and_refuses_a_different_mapping(monkeypatch):
    register_scale_mappings()
    register_scale_mappings()
    assert mappings(NAME) is SCALE_MAPPINGS[NAME] and SCALE_MAPPINGS[NAME].name == NAME
    # a reloaded module's equal mapping is the same mapping; another one under the name is not
    monkeypatch.setitem(scale_mappings.SCALE_MAPPINGS, NAME, BoundedScale(1.0, 2.0))
    register_scale_mappings()
    monkeypatch.setitem(scale_mappings.SCALE_MAPPINGS, NAME, BoundedScale(1.0, 3.0))
    with pytest.raises(RuntimeError, match=f"scale mapping '{NAME}' is already registered"):
        register_scale_mappings()


@pytest.mark.parametrize("args", [(1.0, 1.0), (2.5, 2.0), (1.0, 2.0, 0.0), (0.005, 2.0)])
def test_bad_bounds_are_refused(args):
    with pytest.raises(ValueError, match="0 < min_val < value_at_zero < max_val"):
        BoundedScale(*args)


RELOAD = """
import sys
from benchmarl.hydra_config import reload_experiment_from_file
from tensordict.nn import NormalParamExtractor
assert "benchmarl_gaingain" not in sys.modules
experiment = reload_experiment_from_file(sys.argv[1])  # hydra's plugin registers the package
used = [m.scale_mapping for m in experiment.policy.modules() if isinstance(m, NormalParamExtractor)]
print(experiment.algorithm_config.scale_mapping, len(used), {type(m).__name__ for m in used})
"""


def test_a_mappo_run_with_it_trains_and_reloads_through_hydra_in_a_fresh_process(tmp_path):
    done = run_benchmarl(
        tmp_path, "model=attention_gain", "task=vmas/simple_tag", f"algorithm.scale_mapping={NAME}",
        hydra_dir=tmp_path,  # hydra's folder next to the run, where BenchMARL's reload looks for it
    )
    assert done.returncode == 0, done.stderr[-3000:]
    checkpoint = sorted(tmp_path.glob("*/checkpoints/checkpoint_*.pt"))[-1]
    reloaded = subprocess.run(
        [sys.executable, "-c", RELOAD, str(checkpoint)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert reloaded.returncode == 0, reloaded.stderr[-3000:]
    assert reloaded.stdout.strip().splitlines()[-1] == f"{NAME} 2 {{'BoundedScale'}}"  # simple_tag's two groups
