"""DenseFusion (Wang et al. 2019) of per-pixel RGB features with per-point geometry features.

Each point takes the CNN feature of ITS pixel in ITS view (:func:`gather_pixel_features`), so two
points close in space can carry features of different images. :class:`DenseFusion` then maps the
RGB and geometry features point-wise, and builds one global feature per sample by an MLP and an
average over ALL points of the sample (all its views), repeated onto every point.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["feature_pixel_of", "gather_pixel_features", "gather_pixel_features_naive", "DenseFusion"]


def feature_pixel_of(coord: torch.Tensor, image_extent: int, feature_extent: int) -> torch.Tensor:
    """Feature-map column (or row) holding the centre of an image column (or row).

    The feature map is taken to span the whole image, so full-resolution pixel ``u`` (centre at
    ``u + 0.5`` in edge coordinates) falls in feature pixel ``floor((u + 0.5) * W' / W)``,
    computed in integers and clamped to ``0..W'-1``.

    Args:
        coord: integer pixel coordinates (any shape), ``0..image_extent-1``.
        image_extent: ``W`` (or ``H``) of the full-resolution image.
        feature_extent: ``W'`` (or ``H'``) of the feature map.
    """
    return (
        ((2 * coord + 1) * feature_extent)
        .div(2 * image_extent, rounding_mode="floor")
        .clamp_(0, feature_extent - 1)
    )


def _check_gather(
    feature_maps: torch.Tensor, view_index: torch.Tensor, pixel_uv: torch.Tensor, image_size: tuple[int, int]
) -> None:
    if feature_maps.ndim != 5:
        raise ValueError(f"feature_maps must be (B, V, C, H', W'), got {tuple(feature_maps.shape)}")
    B = feature_maps.shape[0]
    if view_index.ndim != 2 or view_index.shape[0] != B or view_index.is_floating_point():
        raise ValueError(
            f"view_index must be an integer (B, N) tensor with B = {B}, "
            f"got {tuple(view_index.shape)} {view_index.dtype}"
        )
    if pixel_uv.shape != (*view_index.shape, 2) or pixel_uv.is_floating_point():
        raise ValueError(
            f"pixel_uv must be an integer (B, N, 2) tensor = {(*view_index.shape, 2)}, "
            f"got {tuple(pixel_uv.shape)} {pixel_uv.dtype}"
        )
    if len(image_size) != 2 or min(image_size) < 1:
        raise ValueError(f"image_size must be (H, W) >= 1, got {image_size!r}")


def gather_pixel_features(
    feature_maps: torch.Tensor, view_index: torch.Tensor, pixel_uv: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """The feature of each point's own pixel in its own view (nearest feature pixel).

    Args:
        feature_maps: ``(B, V, C, H', W')`` per-view feature maps spanning the images.
        view_index: ``(B, N)`` int, the view (``0..V-1``) that produced each point.
        pixel_uv: ``(B, N, 2)`` int, the point's pixel ``(u, v) = (column, row)`` in the
            FULL-resolution image of size ``image_size``.
        image_size: ``(H, W)`` of the full-resolution images.

    Returns:
        ``(B, C, N)`` features (a view of a ``(B, N, C)`` tensor); differentiable with respect
        to ``feature_maps``.
    """
    _check_gather(feature_maps, view_index, pixel_uv, image_size)
    B, _, _, Hf, Wf = feature_maps.shape
    u = feature_pixel_of(pixel_uv[..., 0], image_size[1], Wf)
    v = feature_pixel_of(pixel_uv[..., 1], image_size[0], Hf)
    batch = torch.arange(B, device=feature_maps.device)[:, None]
    # Advanced indexing reads only the N selected pixels, never copying the maps.
    return feature_maps[batch, view_index, :, v, u].transpose(1, 2)


def gather_pixel_features_naive(
    feature_maps: torch.Tensor, view_index: torch.Tensor, pixel_uv: torch.Tensor, image_size: tuple[int, int]
) -> torch.Tensor:
    """Same Args/Returns as :func:`gather_pixel_features`; one point at a time, in Python integers."""
    _check_gather(feature_maps, view_index, pixel_uv, image_size)
    B, _, C, Hf, Wf = feature_maps.shape
    H, W = image_size
    N = view_index.shape[1]
    out = feature_maps.new_empty(B, C, N)
    for b in range(B):
        for n in range(N):
            u, v = (int(c) for c in pixel_uv[b, n])
            uf = min(Wf - 1, max(0, (2 * u + 1) * Wf // (2 * W)))
            vf = min(Hf - 1, max(0, (2 * v + 1) * Hf // (2 * H)))
            out[b, :, n] = feature_maps[b, int(view_index[b, n]), :, vf, uf]
    return out


def _conv_relu(in_channels: int, widths: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in widths:
        layers += [nn.Conv1d(in_channels, width, 1), nn.ReLU(inplace=True)]
        in_channels = width
    return nn.Sequential(*layers)


class DenseFusion(nn.Module):
    """Point-wise fusion of RGB and geometry features plus a global feature of the sample.

    Output per point, in this channel order: the raw RGB and geometry features, each mapped to
    ``point_width`` (1x1 conv + ReLU), and the global feature: an MLP (1x1 convs + ReLU) on
    the mapped pair, averaged over all ``N`` points and repeated. Paper widths:
    128 + 128 + 256 + 256 + 1024 = 1792 channels.
    """

    def __init__(
        self,
        rgb_channels: int,
        geometry_channels: int,
        point_width: int = 256,
        global_widths: Sequence[int] = (512, 1024),
    ) -> None:
        super().__init__()
        self.rgb_channels = rgb_channels
        self.geometry_channels = geometry_channels
        self.rgb_mlp = _conv_relu(rgb_channels, (point_width,))
        self.geometry_mlp = _conv_relu(geometry_channels, (point_width,))
        self.global_mlp = _conv_relu(2 * point_width, global_widths)
        self.out_channels = rgb_channels + geometry_channels + 2 * point_width + global_widths[-1]

    def forward(self, rgb_features: torch.Tensor, geometry_features: torch.Tensor) -> torch.Tensor:
        """
        Args:
            rgb_features: ``(B, rgb_channels, N)`` pixel features of the points.
            geometry_features: ``(B, geometry_channels, N)`` PointNet++ features.

        Returns:
            ``(B, out_channels, N)`` fused features.
        """
        B, _, N = geometry_features.shape
        if (
            rgb_features.shape != (B, self.rgb_channels, N)
            or geometry_features.shape[1] != self.geometry_channels
        ):
            raise ValueError(
                f"rgb_features must be (B, {self.rgb_channels}, N) and geometry_features (B, "
                f"{self.geometry_channels}, N), got {tuple(rgb_features.shape)} and "
                f"{tuple(geometry_features.shape)}"
            )
        point = torch.cat([self.rgb_mlp(rgb_features), self.geometry_mlp(geometry_features)], dim=1)
        pooled = self.global_mlp(point).mean(dim=-1, keepdim=True)  # over all points of all views
        return torch.cat([rgb_features, geometry_features, point, pooled.expand(-1, -1, N)], dim=1)
