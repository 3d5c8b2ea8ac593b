"""MV6DNet: presets, shapes for any view count, gradients, per-view gathering, exact symmetries."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import pytest
import torch

from mv6d.model import (
    MODEL_PRESETS,
    ModelConfig,
    MV6DNet,
    NetOutput,
    SetAbstractionConfig,
    count_parameters,
    model_config,
    model_config_from_dict,
)
from mv6d.model.densefusion import (
    DenseFusion,
    feature_pixel_of,
    gather_pixel_features,
    gather_pixel_features_naive,
)

H, W = 64, 96



TINY = ModelConfig(
    points_per_view=40,
    image_scale=1.0,
    sa_levels=(
        SetAbstractionConfig(0.25, (0.1, 0.25), (8, 16), ((8, 16), (8, 16))),
        SetAbstractionConfig(0.5, (0.5,), (8,), ((16, 16),)),
    ),
    fp_mlps=((16,), (16,)),
    resnet_depth=18,
    resnet_widths=(4, 8, 8, 16),
    resnet_dilated=False,
    psp_pool_sizes=(1, 2),
    psp_branch_width=4,
    psp_bottleneck_width=16,
    psp_up_widths=(8, 8, 8),
    psp_dropout=(0.1, 0.1),
    rgb_feature_width=8,
    fusion_point_width=8,
    fusion_global_widths=(16, 16),
    head_widths=(16, 12),
)


def _batch(
    B: int, V: int, per_view: int, seed: int = 0, dtype: torch.dtype = torch.float32
) -> SimpleNamespace:
    """Random points in a 0.5 m box, each with a random pixel of its view (MultiViewBatch fields)."""
    g = torch.Generator().manual_seed(seed)
    N = V * per_view
    return SimpleNamespace(
        points=(torch.rand(B, N, 3, generator=g, dtype=torch.float64) * 0.5).to(dtype),
        rgb_points=torch.rand(B, N, 3, generator=g, dtype=torch.float64).to(dtype),
        normals=torch.nn.functional.normalize(
            torch.randn(B, N, 3, generator=g, dtype=torch.float64), dim=-1
        ).to(dtype),
        view_index=torch.arange(V).repeat_interleave(per_view).expand(B, N).contiguous(),
        pixel_uv=torch.stack(
            [torch.randint(0, W, (B, N), generator=g), torch.randint(0, H, (B, N), generator=g)], dim=-1
        ),
        images=torch.rand(B, V, 3, H, W, generator=g, dtype=torch.float64).to(dtype),
    )


def _point_wise(out: NetOutput) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return out.seg_logits, out.centre_offsets, out.keypoint_offsets


# --- configuration -------------------------------------------------------------------------


def test_paper_preset_has_the_reference_numbers() -> None:
    cfg = model_config("paper")
    assert cfg.points_per_view == 12288 and cfg.resnet_depth == 34 and cfg.resnet_dilated
    assert cfg.rgb_feature_width == 128 and cfg.geometry_feature_width == 128
    assert cfg.fused_feature_width == 1792 and cfg.head_widths == (1024, 512, 128)
    assert cfg.psp_pool_sizes == (1, 2, 3, 6) and len(cfg.psp_up_widths) == 3
    centroids = [12288]
    for level in cfg.sa_levels:
        centroids.append(round(centroids[-1] * level.npoint_fraction))
    assert centroids[1:] == [2048, 1024, 512, 128]
    assert cfg.sa_levels[0].radii_m == (0.0175, 0.025) and cfg.sa_levels[0].nsamples == (16, 32)
    assert cfg == ModelConfig()


def test_presets_build_and_count_parameters() -> None:
    counts = {}
    for name in MODEL_PRESETS:
        net = MV6DNet(model_config(name))
        counts[name] = count_parameters(net)
        assert net.fusion.out_channels == net.cfg.fused_feature_width
    print("parameters:", {k: f"{v / 1e6:.3f} M" for k, v in counts.items()})
    assert counts["cpu"] < counts["paper"] / 10


def test_unknown_preset_lists_the_names() -> None:
    with pytest.raises(ValueError, match=r"unknown model preset 'tiny'; expected one of \['cpu', 'paper'\]"):
        model_config("tiny")


def test_config_round_trip_through_json() -> None:
    for cfg in (*MODEL_PRESETS.values(), TINY):
        assert model_config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match=r"unknown keys \['depth'\]"):
        model_config_from_dict({"depth": 3})


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(fp_mlps=((16,),)), "fp_mlps must have one entry per set-abstraction level"),
        (dict(image_scale=0.0), r"image_scale must be in \(0, 1\]"),
        (dict(resnet_depth=50), "resnet_depth must be 18 or 34"),
        (dict(sampling="grid"), "sampling must be 'fps' or 'random'"),
        (dict(num_classes=1), "num_classes must be >= 2"),
        (dict(head_widths=()), "head_widths must be a non-empty tuple"),
    ],
)
def test_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(TINY, **kwargs)


def test_set_abstraction_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="one entry per scale"):
        SetAbstractionConfig(0.5, (0.1, 0.2), (8,), ((8,), (8,)))
    with pytest.raises(ValueError, match=r"npoint_fraction must be in \(0, 1\]"):
        SetAbstractionConfig(1.5, (0.1,), (8,), ((8,),))


# --- gathering pixel features --------------------------------------------------------------


def test_feature_pixel_of_maps_pixel_centres() -> None:
    u = torch.arange(8)
    assert feature_pixel_of(u, 8, 8).tolist() == list(range(8))
    assert feature_pixel_of(u, 8, 4).tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert feature_pixel_of(u, 8, 3).tolist() == [0, 0, 0, 1, 1, 2, 2, 2]  # (2u+1)*3 // 16


def test_gather_matches_naive_and_reads_the_points_own_view() -> None:
    B, V, C, Hf, Wf = 2, 3, 4, 5, 7
    # Every entry encodes (sample, view, channel, row, column): the gathered value says where it came from.
    code = (
        torch.arange(B)[:, None, None, None, None] * 10000
        + torch.arange(V)[None, :, None, None, None] * 1000
        + torch.arange(C)[None, None, :, None, None] * 100
        + torch.arange(Hf)[None, None, None, :, None] * 10
        + torch.arange(Wf)[None, None, None, None, :]
    ).double()
    g = torch.Generator().manual_seed(0)
    N = 50
    view_index = torch.randint(0, V, (B, N), generator=g)
    pixel_uv = torch.stack(
        [torch.randint(0, 70, (B, N), generator=g), torch.randint(0, 50, (B, N), generator=g)], -1
    )
    out = gather_pixel_features(code, view_index, pixel_uv, (50, 70))
    assert out.shape == (B, C, N)
    assert torch.equal(out, gather_pixel_features_naive(code, view_index, pixel_uv, (50, 70)))
    decoded_b, decoded_v = out // 10000, out % 10000 // 1000
    assert (decoded_b == torch.arange(B)[:, None, None]).all() and (decoded_v == view_index[:, None]).all()
    assert ((out % 100 // 10) == (pixel_uv[:, None, :, 1] // 10)).all()  # 50 rows -> 5 feature rows
    assert ((out % 10) == (pixel_uv[:, None, :, 0] // 10)).all()  # 70 columns -> 7 feature columns


def test_gather_errors() -> None:
    maps = torch.zeros(1, 2, 3, 4, 4)
    with pytest.raises(ValueError, match=r"feature_maps must be \(B, V, C, H', W'\)"):
        gather_pixel_features(
            maps[0], torch.zeros(1, 5, dtype=torch.long), torch.zeros(1, 5, 2, dtype=torch.long), (8, 8)
        )
    with pytest.raises(ValueError, match="view_index must be an integer"):
        gather_pixel_features(maps, torch.zeros(1, 5), torch.zeros(1, 5, 2, dtype=torch.long), (8, 8))
    with pytest.raises(ValueError, match=r"pixel_uv must be an integer \(B, N, 2\)"):
        gather_pixel_features(
            maps, torch.zeros(1, 5, dtype=torch.long), torch.zeros(1, 5, 3, dtype=torch.long), (8, 8)
        )


def test_network_point_features_come_from_their_own_view() -> None:
    """Changing one view's image changes the RGB features of that view's points only."""
    torch.manual_seed(0)
    net = MV6DNet(TINY).eval()
    batch = _batch(1, 3, 30)
    changed = SimpleNamespace(**vars(batch))
    changed.images = batch.images.clone()
    changed.images[:, 1] = torch.rand(3, H, W)
    with torch.no_grad():
        before = gather_pixel_features(
            net.image_features(batch.images), batch.view_index, batch.pixel_uv, (H, W)
        )
        after = gather_pixel_features(
            net.image_features(changed.images), batch.view_index, batch.pixel_uv, (H, W)
        )
    same = (before - after).abs().amax(dim=1)[0] < 1e-6  # (N,)
    assert torch.equal(same, batch.view_index[0] != 1)


# --- the network -----------------------------------------------------------------------------


def test_shapes_for_one_to_three_views_with_one_model() -> None:
    torch.manual_seed(0)
    net = MV6DNet(TINY)
    for mode in ("train", "eval"):
        getattr(net, mode)()
        for V in (1, 2, 3):
            B, N = 2, V * TINY.points_per_view
            out = net(_batch(B, V, TINY.points_per_view, seed=V))
            assert isinstance(out, NetOutput)
            assert out.seg_logits.shape == (B, N, TINY.num_classes)
            assert out.centre_offsets.shape == (B, N, 3)
            assert out.keypoint_offsets.shape == (B, N, TINY.num_keypoints, 3)
            assert all(t.is_contiguous() and torch.isfinite(t).all() for t in out if t is not None)


def test_image_seg_head_gives_pixel_logits_and_leaves_the_point_outputs_alone() -> None:
    torch.manual_seed(0)
    plain = MV6DNet(TINY).eval()
    with_head = MV6DNet(dataclasses.replace(TINY, image_seg_head=True)).eval()
    missing, unexpected = with_head.load_state_dict(plain.state_dict(), strict=False)
    assert sorted(missing) == ["image_seg.bias", "image_seg.weight"] and not unexpected
    batch = _batch(2, 3, 30, seed=6)
    with torch.no_grad():
        a, b = plain(batch), with_head(batch)
        maps = with_head.image_features(batch.images)
    assert a.image_seg_logits is None
    for name in ("seg_logits", "centre_offsets", "keypoint_offsets"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name))
    B, V, C, h, w = b.image_seg_logits.shape
    assert (B, V, C, (h, w)) == (2, 3, TINY.num_classes, tuple(maps.shape[-2:]))
    # a 1 x 1 convolution: at each pixel, weight @ feature + bias
    weight, bias = with_head.image_seg.weight[:, :, 0, 0], with_head.image_seg.bias
    expected = torch.einsum("ck,bvkhw->bvchw", weight, maps) + bias[:, None, None]
    torch.testing.assert_close(b.image_seg_logits, expected, rtol=1e-5, atol=1e-5)
    # its loss trains the CNN (and only the head and the CNN)
    with_head.train().zero_grad()
    with_head(batch).image_seg_logits.logsumexp(2).mean().backward()
    reached = {n.split(".", 1)[0] for n, p in with_head.named_parameters() if p.grad is not None and p.grad.abs().max() > 0}
    assert reached == {"cnn", "image_seg"}
    with pytest.raises(ValueError, match="image_seg_head must be a bool"):
        dataclasses.replace(TINY, image_seg_head=1)


def test_single_sample_single_view_trains() -> None:
    """B = 1, V = 1 in training mode: batch norm always sees more than one value per channel."""
    torch.manual_seed(0)
    out = MV6DNet(TINY).train()(_batch(1, 1, 40))
    assert out.seg_logits.shape == (1, 40, 12)


def test_gradients_reach_every_parameter() -> None:
    torch.manual_seed(0)
    net = MV6DNet(TINY).train()
    out = net(_batch(2, 2, 40))
    loss = (
        out.seg_logits.logsumexp(-1).mean()
        + out.centre_offsets.abs().mean()
        + out.keypoint_offsets.abs().mean()
    )
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None]
    assert not missing, missing
    assert all(torch.isfinite(p.grad).all() for p in net.parameters())
    zero = [n for n, p in net.named_parameters() if p.grad.abs().max() == 0]
    assert not zero, zero


def test_view_order_does_not_matter() -> None:
    """Relabelling the views (images and view_index together) leaves every output unchanged."""
    torch.manual_seed(0)
    net = MV6DNet(TINY).eval()
    batch = _batch(2, 3, 30, seed=4)
    perm = torch.tensor([2, 0, 1])  # new view j is old view perm[j]
    relabel = torch.argsort(perm)  # old view i is new view relabel[i]
    permuted = SimpleNamespace(**vars(batch))
    permuted.images = batch.images[:, perm]
    permuted.view_index = relabel[batch.view_index]
    with torch.no_grad():
        a, b = net(batch), net(permuted)
    for x, y in zip(_point_wise(a), _point_wise(b)):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)


def test_cached_per_view_image_maps_give_the_same_outputs() -> None:
    """Maps computed one view at a time and passed in equal a full forward (eval mode)."""
    torch.manual_seed(0)
    net = MV6DNet(TINY).eval()
    batch = _batch(1, 3, 30, seed=5)
    with torch.no_grad():
        per_view = [net.image_features(batch.images[:, v : v + 1]) for v in range(3)]
        maps = torch.cat(per_view, dim=1)
        a, b = net(batch), net(batch, image_maps=maps)
    for x, y in zip(_point_wise(a), _point_wise(b)):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="image_maps must have shape"):
        net(batch, image_maps=maps[:, :2])


def test_outputs_invariant_to_translating_the_cloud() -> None:
    torch.manual_seed(0)
    net = MV6DNet(TINY).double().eval()
    batch = _batch(2, 2, 40, seed=5, dtype=torch.float64)
    shifted = SimpleNamespace(**vars(batch))
    shifted.points = batch.points + torch.tensor([0.4, -0.3, 1.7], dtype=torch.float64)
    with torch.no_grad():
        for x, y in zip(_point_wise(net(batch)), _point_wise(net(shifted))):
            torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-9)


def test_permuting_points_permutes_outputs_when_balls_hold_every_neighbour() -> None:
    """Exact equivariance needs FPS to start at the same point (index 0 kept in place) and every
    ball to hold all its neighbours (nsample >= N), so that 'the first nsample in index order'
    does not depend on the order."""
    cfg = dataclasses.replace(
        TINY,
        sa_levels=(
            SetAbstractionConfig(0.25, (0.1, 0.25), (80, 80), ((8, 16), (8, 16))),
            SetAbstractionConfig(0.5, (0.5,), (20,), ((16, 16),)),
        ),
    )
    torch.manual_seed(0)
    net = MV6DNet(cfg).double().eval()
    batch = _batch(1, 2, 40, seed=6, dtype=torch.float64)
    perm = torch.cat(
        [torch.zeros(1, dtype=torch.long), 1 + torch.randperm(79, generator=torch.Generator().manual_seed(1))]
    )
    permuted = SimpleNamespace(**vars(batch))
    for name in ("points", "rgb_points", "normals", "view_index", "pixel_uv"):
        setattr(permuted, name, getattr(batch, name)[:, perm])
    with torch.no_grad():
        for x, y in zip(_point_wise(net(batch)), _point_wise(net(permuted))):
            torch.testing.assert_close(x[:, perm], y, rtol=1e-9, atol=1e-9)


def test_samples_of_a_batch_are_independent_in_eval() -> None:
    torch.manual_seed(0)
    net = MV6DNet(TINY).eval()
    batch = _batch(3, 2, 40, seed=7)
    with torch.no_grad():
        together = net(batch)
        for b in range(3):
            alone = net(SimpleNamespace(**{k: v[b : b + 1] for k, v in vars(batch).items()}))
            for x, y in zip(_point_wise(together), _point_wise(alone)):
                torch.testing.assert_close(x[b : b + 1], y, rtol=1e-4, atol=1e-5)


def test_global_feature_pools_over_all_views() -> None:
    """The global channels are the same for every point, and move when any view's points move."""
    torch.manual_seed(0)
    fusion = DenseFusion(4, 6, 5, (7,))
    rgb, geo = torch.randn(2, 4, 30), torch.randn(2, 6, 30)
    out = fusion(rgb, geo)
    assert out.shape == (2, 4 + 6 + 10 + 7, 30) and fusion.out_channels == 27
    torch.testing.assert_close(out[:, :4], rgb)
    torch.testing.assert_close(out[:, 4:10], geo)
    glob = out[:, -7:]
    assert torch.equal(glob, glob[:, :, :1].expand_as(glob))
    expected = fusion.global_mlp(out[:, 10:20]).mean(dim=-1)
    torch.testing.assert_close(glob[:, :, 0], expected)


def test_network_input_errors() -> None:
    net = MV6DNet(TINY).eval()
    batch = _batch(1, 2, 20)
    bad = SimpleNamespace(**vars(batch))
    bad.view_index = batch.view_index.clone()
    bad.view_index[0, 5] = 2
    with pytest.raises(ValueError, match=r"point 5 of sample 0 has view_index 2.*expected a view in 0..1"):
        net(bad)
    bad = SimpleNamespace(**vars(batch))
    bad.pixel_uv = batch.pixel_uv.clone()
    bad.pixel_uv[0, 3, 0] = W
    with pytest.raises(ValueError, match=r"point 3 of sample 0 .* inside 96x64 images"):
        net(bad)
    bad = SimpleNamespace(**vars(batch))
    bad.normals = batch.normals[:, :10]
    with pytest.raises(ValueError, match=r"batch.normals must be a floating \(1, 40, 3\) tensor"):
        net(bad)
    with pytest.raises(ValueError, match="missing or not tensors: \\['images'\\]"):
        net(SimpleNamespace(**{k: v for k, v in vars(batch).items() if k != "images"}))
    with pytest.raises(ValueError, match="cfg must be a ModelConfig"):
        MV6DNet("paper")


def test_cpu_preset_runs_at_its_size() -> None:
    cfg = model_config("cpu")
    torch.manual_seed(0)
    net = MV6DNet(cfg).eval()
    g = torch.Generator().manual_seed(0)
    V, N = 3, 3 * cfg.points_per_view
    batch = SimpleNamespace(
        points=torch.rand(1, N, 3, generator=g) * 0.6,
        rgb_points=torch.rand(1, N, 3, generator=g),
        normals=torch.nn.functional.normalize(torch.randn(1, N, 3, generator=g), dim=-1),
        view_index=torch.randint(0, V, (1, N), generator=g),
        pixel_uv=torch.stack(
            [torch.randint(0, 640, (1, N), generator=g), torch.randint(0, 480, (1, N), generator=g)], -1
        ),
        images=torch.rand(1, V, 3, 480, 640, generator=g),
    )
    with torch.no_grad():
        out = net(batch)
    assert out.keypoint_offsets.shape == (1, N, 8, 3)
