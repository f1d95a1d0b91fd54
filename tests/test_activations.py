"""The package's Tanh: torch's tanh computed through the logistic function, with tanh's backward."""

import pytest
import torch
from torch.func import grad, vmap

from benchmarl_gaingain.models.activations import logistic_tanh, Tanh

# float32 tanh through 2 sigmoid(2x) - 1: at most 1.8e-7 from torch.tanh (module docstring)
FORWARD_TOLERANCE = 2.5e-7


@pytest.fixture
def inputs():
    return torch.cat([torch.linspace(-30, 30, 100_001), torch.tensor([0.0, -0.0, 1e-30, -1e-30])])


def test_it_is_tanh(inputs):
    assert isinstance(Tanh(), torch.nn.Tanh)  # what isinstance checks and the exports read
    assert (Tanh()(inputs) - torch.tanh(inputs)).abs().max() <= FORWARD_TOLERANCE
    assert Tanh()(inputs).abs().max() <= 1.0


def test_limits_and_nan():
    out = Tanh()(torch.tensor([float("inf"), float("-inf"), float("nan"), 1e4, -1e4]))
    assert out[:2].tolist() == [1.0, -1.0] and out[2].isnan() and out[3:].tolist() == [1.0, -1.0]


def test_gradient_is_tanhs(inputs):
    x = inputs.clone().requires_grad_()
    Tanh()(x).sum().backward()
    # 1 - y^2 of the saved output, which is within FORWARD_TOLERANCE of torch's tanh
    assert (x.grad - (1 - torch.tanh(inputs) ** 2)).abs().max() <= 2 * FORWARD_TOLERANCE


def test_recorded_and_unrecorded_passes_give_the_same_numbers(inputs):
    x = inputs.clone().requires_grad_()
    with torch.no_grad():
        unrecorded = Tanh()(inputs)
    assert torch.equal(Tanh()(x).detach(), unrecorded)
    assert torch.equal(logistic_tanh(inputs), unrecorded)  # the in-place passes: the out-of-place numbers
    assert Tanh()(x).grad_fn is not None


def test_torch_func_and_tracing():
    x = torch.randn(5, 7, generator=torch.Generator().manual_seed(1))
    per_row = vmap(grad(lambda row: Tanh()(row).sum()))(x)
    assert (per_row - (1 - torch.tanh(x) ** 2)).abs().max() <= 1e-6
    traced = torch.jit.trace(Tanh(), x)
    assert torch.equal(traced(x), Tanh()(x))


def test_in_place_passes_leave_the_input_alone(inputs):
    # the unrecorded and custom-backward passes compute in place on a tensor of their own
    x = inputs.clone().requires_grad_()
    Tanh()(x).sum().backward()
    with torch.no_grad():
        Tanh()(x)
    assert torch.equal(x.detach(), inputs)
