"""The MV6D network: PointNet++ (geometry), PSPNet (RGB, shared by all views), DenseFusion and
point-wise heads for segmentation, centre offsets and keypoint offsets.

- ``config``: :class:`ModelConfig`, the presets ``"paper"`` and ``"cpu"``.
- ``pointnet2``: sampling, ball query, interpolation (with naive twins), SA/FP layers.
- ``resnet``, ``pspnet``: the image encoder-decoder; torchvision ResNet-34 weight loading.
- ``densefusion``: per-point gather of pixel features, fusion with a global feature.
- ``heads``, ``network``: :class:`MV6DNet` and its :class:`NetOutput`.
- ``object_keypoints``: the optional object-level keypoint network run after centre voting.
"""

from mv6d.model.config import (
    MODEL_PRESETS,
    ModelConfig,
    ObjectNetConfig,
    SetAbstractionConfig,
    model_config,
    model_config_from_dict,
)
from mv6d.model.network import MV6DNet, NetOutput, count_parameters
from mv6d.model.resnet import load_torchvision_resnet34_weights

__all__ = [
    "MODEL_PRESETS",
    "ModelConfig",
    "ObjectNetConfig",
    "SetAbstractionConfig",
    "model_config",
    "model_config_from_dict",
    "MV6DNet",
    "NetOutput",
    "count_parameters",
    "load_torchvision_resnet34_weights",
]
