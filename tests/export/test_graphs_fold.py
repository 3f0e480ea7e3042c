"""Folding the ResNet's frozen batch norms into its convolutions (edgeflow.export.graphs)."""

from __future__ import annotations

import copy

import pytest

torch = pytest.importorskip("torch")
torchvision = pytest.importorskip("torchvision")


def test_fold_batch_norms_keeps_the_backbone_output_and_removes_every_norm():
    from torchvision.ops.misc import FrozenBatchNorm2d

    from edgeflow.export.graphs import fold_batch_norms

    torch.manual_seed(0)
    net = torchvision.models.resnet18(weights=None, norm_layer=FrozenBatchNorm2d).eval()
    with torch.no_grad():
        for m in net.modules():  # non-trivial statistics, so an unfolded or misfolded norm shows
            if isinstance(m, FrozenBatchNorm2d):
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_()
                m.running_mean.normal_()
                m.running_var.uniform_(0.5, 2.0)
    x = torch.randn(2, 3, 64, 96)
    folded = copy.deepcopy(net)
    assert fold_batch_norms(folded) == 20  # stem + 8 blocks x 2 + 3 downsamples
    assert not any(isinstance(m, FrozenBatchNorm2d) for m in folded.modules())
    with torch.no_grad():
        ref, out = net(x), folded(x)
    assert float((ref - out).abs().max()) <= 1e-5 * float(ref.abs().max())
    assert any(isinstance(m, FrozenBatchNorm2d) for m in net.modules()), "the original was modified"
