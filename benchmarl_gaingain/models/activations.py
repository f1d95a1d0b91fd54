"""tanh through the logistic function: the same activation, several times faster on CPUs where
torch's own tanh is slow.

torch computes ``tanh`` on the CPU with MKL's vector math, which on this project's AMD EPYC
cores runs at about 5 ns per element whatever the thread count or ``ATEN_CPU_CAPABILITY``:
6-7 ms for one tanh over the 1.2M features of an attention layer's queries, keys and values on
a MAPPO minibatch, against 1 ms for ``torch.sigmoid`` or numpy's ``tanh``
(results/bench/README.md). tanh(x) = 2 sigmoid(2x) - 1 exactly; in float32 the two differ by
at most 1.8e-7 (torch's tanh itself is 3e-8 from the float64 value).

``Tanh`` is a ``torch.nn.Tanh`` (``isinstance`` checks and the per-agent exports that read
activations by class name treat it as tanh), used by the attention gain's yaml and the sweep's
baselines alike. Its backward is tanh's, 1 - y^2 from the saved output, one pass instead of
the three of the logistic form's own autograd graph.
"""

from __future__ import annotations

import torch
from torch import nn, Tensor


def traced_or_transformed(x: Tensor) -> bool:
    """Whether ``x`` flows through a graph being traced (TorchScript, ONNX, torch.compile) or a
    torch.func transform (torchrl's losses vmap critics over parameter sets): calls that must
    use ops those know, with shapes that do not depend on the data."""
    return (
        torch.jit.is_tracing()
        or torch.compiler.is_compiling()
        or torch._C._functorch.is_functorch_wrapped_tensor(x)
    )


def logistic_tanh(x: Tensor) -> Tensor:
    """tanh(x) as 2 sigmoid(2x) - 1, in ops that autograd, tracers and torch.func can follow."""
    return torch.sigmoid(2 * x) * 2 - 1


def _logistic_tanh_unrecorded(x: Tensor) -> Tensor:
    """The same numbers as ``logistic_tanh``, bit for bit, computed in place on one fresh tensor
    (one allocation instead of four: 1.0-2.2x as fast on the attention layers' activations,
    results/bench/README.md). Only where no graph records the ops: autograd would need the
    sigmoid's output that the in-place ops overwrite."""
    return torch.mul(x, 2).sigmoid_().mul_(2).sub_(1)


class _LogisticTanhFunction(torch.autograd.Function):
    generate_vmap_rule = True

    @staticmethod
    def forward(x: Tensor) -> Tensor:
        return _logistic_tanh_unrecorded(x)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad_output: Tensor) -> Tensor:
        (output,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad_output, output)


class Tanh(nn.Tanh):
    """torch.nn.Tanh computed as 2 sigmoid(2x) - 1 (module docstring)."""

    def forward(self, x: Tensor) -> Tensor:
        # Traced graphs and torch.func transforms get the same numbers from ops they know; the
        # custom backward where autograd records a plain tensor; in place where nothing records.
        if traced_or_transformed(x):
            return logistic_tanh(x)
        if x.requires_grad and torch.is_grad_enabled():
            return _LogisticTanhFunction.apply(x)
        return _logistic_tanh_unrecorded(x)
