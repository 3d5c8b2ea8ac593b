"""ResNet backbone, torchvision weight loading, PSPNet shapes and per-view weight sharing."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mv6d.model import ModelConfig, MV6DNet, SetAbstractionConfig, count_parameters
from mv6d.model.pspnet import PSPNet, PyramidPooling
from mv6d.model.resnet import ResNet, load_torchvision_resnet34_weights

# torchvision's published parameter counts (resnet18: 11,689,512; resnet34: 21,797,672) minus
# the classifier fc (512 * 1000 + 1000 = 513,000), which this backbone does not have.
TORCHVISION_PARAMS_WITHOUT_FC = {18: 11_689_512 - 513_000, 34: 21_797_672 - 513_000}



def _torchvision_resnet34_state_dict(seed: int = 0, with_counters: bool = True) -> dict[str, torch.Tensor]:
    """A random state dict with torchvision's resnet34 key names and shapes, written out by hand."""
    g = torch.Generator().manual_seed(seed)
    state: dict[str, torch.Tensor] = {}

    def bn(prefix: str, c: int) -> None:
        state[f"{prefix}.weight"] = torch.rand(c, generator=g) + 0.5
        state[f"{prefix}.bias"] = torch.randn(c, generator=g)
        state[f"{prefix}.running_mean"] = torch.randn(c, generator=g)
        state[f"{prefix}.running_var"] = torch.rand(c, generator=g) + 0.5
        if with_counters:
            state[f"{prefix}.num_batches_tracked"] = torch.tensor(12345)

    state["conv1.weight"] = torch.randn(64, 3, 7, 7, generator=g)
    bn("bn1", 64)
    in_c = 64
    for stage, (blocks, width) in enumerate(zip((3, 4, 6, 3), (64, 128, 256, 512)), start=1):
        for j in range(blocks):
            p = f"layer{stage}.{j}"
            state[f"{p}.conv1.weight"] = torch.randn(width, in_c if j == 0 else width, 3, 3, generator=g)
            bn(f"{p}.bn1", width)
            state[f"{p}.conv2.weight"] = torch.randn(width, width, 3, 3, generator=g)
            bn(f"{p}.bn2", width)
            if j == 0 and stage > 1:
                state[f"{p}.downsample.0.weight"] = torch.randn(width, in_c, 1, 1, generator=g)
                bn(f"{p}.downsample.1", width)
        in_c = width
    state["fc.weight"] = torch.randn(1000, 512, generator=g)
    state["fc.bias"] = torch.randn(1000, generator=g)
    return state


@pytest.mark.parametrize("depth", [18, 34])
def test_resnet_parameter_count_matches_torchvision(depth: int) -> None:
    assert count_parameters(ResNet(depth)) == TORCHVISION_PARAMS_WITHOUT_FC[depth]
    assert count_parameters(ResNet(depth, dilated=True)) == TORCHVISION_PARAMS_WITHOUT_FC[depth]


@pytest.mark.parametrize("dilated,stride", [(False, 32), (True, 8)])
def test_resnet_output_stride(dilated: bool, stride: int) -> None:
    net = ResNet(18, (4, 8, 8, 16), dilated)
    out = net(torch.rand(2, 3, 64, 96))
    assert net.output_stride == stride and out.shape == (2, 16, 64 // stride, 96 // stride)
    with pytest.raises(ValueError, match=r"images must be \(B, 3, H, W\)"):
        net(torch.rand(2, 4, 64, 96))
    with pytest.raises(ValueError, match="depth must be one of"):
        ResNet(50)


def test_torchvision_counts_of_the_generated_state_dict() -> None:
    """The hand-written key list has exactly torchvision's parameter count (a check on the test)."""
    state = _torchvision_resnet34_state_dict()
    learnable = [
        v for k, v in state.items() if not k.startswith("fc.") and k.rsplit(".", 1)[1] in ("weight", "bias")
    ]
    assert sum(v.numel() for v in learnable) == TORCHVISION_PARAMS_WITHOUT_FC[34]


@pytest.mark.parametrize("dilated,with_counters", [(False, True), (True, False)])
def test_load_torchvision_resnet34_weights(tmp_path: Path, dilated: bool, with_counters: bool) -> None:
    state = _torchvision_resnet34_state_dict(with_counters=with_counters)
    path = tmp_path / "resnet34.pth"
    torch.save(state, path)
    backbone = ResNet(34, dilated=dilated)
    load_torchvision_resnet34_weights(backbone, path)
    own = backbone.state_dict()
    for key, value in state.items():
        if key.startswith("fc."):
            assert key not in own
        else:
            assert torch.equal(own[key], value), key
    if not with_counters:
        assert int(own["bn1.num_batches_tracked"]) == 0


def test_load_torchvision_weights_into_the_network(tmp_path: Path) -> None:
    path = tmp_path / "resnet34.pth"
    state = _torchvision_resnet34_state_dict(seed=3)
    torch.save(state, path)
    net = MV6DNet(ModelConfig())
    load_torchvision_resnet34_weights(net.cnn.backbone, path)
    assert torch.equal(net.cnn.backbone.layer3[5].conv2.weight, state["layer3.5.conv2.weight"])
    assert torch.equal(
        net.cnn.backbone.layer4[0].downsample[1].running_var, state["layer4.0.downsample.1.running_var"]
    )


def test_load_torchvision_weights_errors(tmp_path: Path) -> None:
    path = tmp_path / "w.pth"
    state = _torchvision_resnet34_state_dict()
    torch.save(state, path)
    with pytest.raises(ValueError, match="backbone must be a ResNet of depth 34"):
        load_torchvision_resnet34_weights(ResNet(18), path)
    with pytest.raises(ValueError, match="backbone must be a ResNet of depth 34"):
        load_torchvision_resnet34_weights(ResNet(34, (32, 64, 128, 256)), path)
    broken = dict(state)
    del broken["layer2.0.downsample.0.weight"]
    broken["layer5.0.conv1.weight"] = torch.zeros(1)
    torch.save(broken, path)
    with pytest.raises(
        ValueError, match=r"missing keys \['layer2.0.downsample.0.weight'\].*unexpected keys \['layer5"
    ):
        load_torchvision_resnet34_weights(ResNet(34), path)
    wrong = dict(state)
    wrong["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(wrong, path)
    with pytest.raises(ValueError, match=r"wrong shape.*conv1.weight: \(64, 3, 3, 3\) vs \(64, 3, 7, 7\)"):
        load_torchvision_resnet34_weights(ResNet(34), path)
    torch.save([1, 2], path)
    with pytest.raises(ValueError, match="must hold a state dict of tensors"):
        load_torchvision_resnet34_weights(ResNet(34), path)


def _tiny_psp(dilated: bool, up: tuple[int, ...] = (8, 8, 8)) -> PSPNet:
    return PSPNet(18, (4, 8, 8, 16), dilated, (1, 2, 3, 6), 4, 16, up, 6, (0.1, 0.1))


@pytest.mark.parametrize(
    "dilated,up,stride", [(True, (8, 8, 8), 1), (False, (8, 8, 8), 4), (False, (8,), 16)]
)
def test_pspnet_output_resolution(dilated: bool, up: tuple[int, ...], stride: int) -> None:
    net = _tiny_psp(dilated, up)
    out = net(torch.rand(3, 3, 64, 96))
    assert net.output_stride == stride and out.shape == (3, 6, 64 // stride, 96 // stride)


def test_pyramid_pooling_on_maps_smaller_than_its_grids() -> None:
    pool = PyramidPooling(8, 4, 10, (1, 2, 3, 6))
    assert pool(torch.rand(2, 8, 2, 3)).shape == (2, 10, 2, 3)


def test_views_share_the_cnn() -> None:
    """Each view's feature map is the CNN applied to that image alone (eval mode)."""
    cfg = ModelConfig(
        image_scale=0.5,
        sa_levels=(SetAbstractionConfig(0.5, (0.2,), (4,), ((4,),)),),
        fp_mlps=((4,),),
        resnet_depth=18,
        resnet_widths=(4, 8, 8, 16),
        resnet_dilated=False,
        psp_branch_width=4,
        psp_bottleneck_width=8,
        psp_up_widths=(8, 8),
        rgb_feature_width=5,
        fusion_point_width=4,
        fusion_global_widths=(4,),
        head_widths=(4,),
    )
    torch.manual_seed(0)
    net = MV6DNet(cfg).eval()
    images = torch.rand(2, 3, 3, 128, 192)
    with torch.no_grad():
        maps = net.image_features(images)
        assert maps.shape == (2, 3, 5, 8, 12)  # 64 x 96 CNN input, output stride 32 / 2**2
        for b in range(2):
            for v in range(3):
                alone = net.cnn(
                    torch.nn.functional.interpolate(
                        images[b, v : v + 1], size=(64, 96), mode="bilinear", antialias=True
                    )
                )
                torch.testing.assert_close(maps[b, v], alone[0], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("in_channels", [4, 16])
def test_projection_on_channels_last_matches_the_strided_convolution(in_channels: int, threads: int) -> None:
    """The residual projection samples then convolves at stride 1 on channels-last memory (a
    oneDNN AVX2 kernel corrupts the heap on the strided form below 8 input channels): the same
    output and gradients as the plain strided convolution on the contiguous layout."""
    from mv6d.model.resnet import Projection

    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(in_channels)
        proj = Projection(in_channels, 2 * in_channels, 2).train()
        x = torch.randn(6, in_channels, 60, 80, generator=g)
        grad_out = torch.randn(6, 2 * in_channels, 30, 40, generator=g)
        results = []
        for layout in (torch.contiguous_format, torch.channels_last):
            xi = x.clone().contiguous(memory_format=layout).requires_grad_()
            proj.zero_grad()
            out = proj(xi)
            (out * grad_out).sum().backward()
            results.append((out.detach().contiguous(), xi.grad.contiguous(), proj[0].weight.grad.clone()))
        for a, b in zip(*results):  # float32 sums of up to 7,200 products, in another order
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5 * float(a.abs().max()))
    finally:
        torch.set_num_threads(saved)


def test_pspnet_trains_on_channels_last_memory_as_accurately_as_on_the_contiguous_layout() -> None:
    """Training mode runs the CNN on channels-last memory; its output and gradients are as close
    to a float64 run as the contiguous layout's are. Eval mode returns contiguous maps."""
    torch.manual_seed(0)
    net = PSPNet(18, (4, 8, 16, 32), False, (1, 2), 4, 16, (8, 8), 8, (0.0, 0.0)).train()
    images = torch.rand(2, 3, 64, 96)

    def run(channels_last: bool, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        PSPNet.channels_last_training = channels_last
        try:
            net.to(dtype).zero_grad()
            out = net(images.to(dtype))
            assert out.is_contiguous(memory_format=torch.channels_last) == channels_last
            out.square().sum().backward()
            grads = torch.cat([p.grad.flatten() for p in net.parameters()])
            return out.detach().double().contiguous(), grads.double()
        finally:
            PSPNet.channels_last_training = True

    reference = run(False, torch.float64)
    contiguous = run(False, torch.float32)
    channels_last = run(True, torch.float32)
    for ref, a, b in zip(reference, contiguous, channels_last):
        err_contiguous, err_channels_last = (float((x - ref).norm()) for x in (a, b))
        assert err_channels_last <= 4 * err_contiguous + 1e-6 * float(ref.norm())  # float32 rounding: 1.5-1.6x
    assert net.float().eval()(images).is_contiguous()
