"""Scene encoder E_scene (paper Sec. 3.1): ResNet-18 trunk -> f_scene, plus a depth head.

The depth head is the auxiliary task of the paper (trained with the berHu loss,
:func:`sgm.training.losses.berhu_loss`): a small U-Net-style decoder over the trunk's feature maps
(skip connections from layer3, layer2, layer1 and the stem). So that the *global* feature
f_scene also has to carry scene structure (the paper estimates depth "from the scene feature"),
f_scene is projected and added to the decoder's bottleneck.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sgm.models.resnet import IMAGENET_MEAN, IMAGENET_STD, ResNet18, load_pretrained
from sgm.precision import bf16_is_fast


class SceneEncoding(NamedTuple):
    feature: Tensor  # (B, feat_dim)
    depth: Tensor | None  # (B, 1, S, S) metres, > 0; None without a depth head


def _conv_block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class DepthDecoder(nn.Module):
    """Upsampling decoder: layer4 (+ f_scene) -> skips layer3, layer2, layer1, stem -> (B,1,H,W).

    Output is ``softplus(x)`` with the last bias initialised so that the initial prediction is
    about ``depth_init`` metres everywhere.
    """

    def __init__(self, feat_dim: int, width: int = 64, depth_init: float = 3.0):
        super().__init__()
        w = width
        self.bottleneck = nn.Conv2d(512, 4 * w, 1)
        self.from_feature = nn.Linear(feat_dim, 4 * w)
        self.up3 = _conv_block(4 * w + 256, 4 * w)
        self.up2 = _conv_block(4 * w + 128, 2 * w)
        self.up1 = _conv_block(2 * w + 64, w)
        self.up0 = _conv_block(w + 64, w // 2)
        self.head = nn.Conv2d(w // 2, 1, 3, padding=1)
        nn.init.zeros_(self.head.weight)
        nn.init.constant_(self.head.bias, math.log(math.expm1(depth_init)))  # softplus^-1

    @staticmethod
    def _up_cat(x: Tensor, skip: Tensor) -> Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return torch.cat([x, skip], dim=1)

    def forward(self, maps: dict[str, Tensor], feature: Tensor, size: tuple[int, int]) -> Tensor:
        x = F.relu(self.bottleneck(maps["layer4"]) + self.from_feature(feature)[:, :, None, None])
        x = self.up3(self._up_cat(x, maps["layer3"]))
        x = self.up2(self._up_cat(x, maps["layer2"]))
        x = self.up1(self._up_cat(x, maps["layer1"]))
        x = self.up0(self._up_cat(x, maps["stem"]))
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        return F.softplus(self.head(x))


class SceneEncoder(nn.Module):
    """ResNet-18 scene encoder.

    Args:
        feat_dim: size of f_scene = Linear(global average pool of layer4) (no activation).
        depth_head: build the depth decoder (ablation flag D; also needed by the context critic).
        pretrained_path: optional LOCAL torchvision resnet18 state dict loaded strictly into the
            trunk before its ``fc`` is dropped.
        normalize: apply ImageNet mean/std to the input (expects RGB in [0, 1]).
        decoder_width: base width of the depth decoder.
        depth_init: initial depth prediction in metres.

    ``forward(rgb (B,3,S,S) in [0,1]) -> SceneEncoding(feature (B,feat_dim), depth (B,1,S,S)|None)``.
    Works with ``rgb.to(memory_format=torch.channels_last)`` (call
    ``encoder.to(memory_format=torch.channels_last)`` too) and under bf16 autocast.
    """

    def __init__(
        self,
        feat_dim: int = 256,
        depth_head: bool = True,
        pretrained_path: str | None = None,
        normalize: bool = True,
        decoder_width: int = 32,
        depth_init: float = 3.0,
        trunk_bf16: bool | str = False,
    ):
        super().__init__()
        # Only the ResNet trunk runs in bf16 when asked: on CPUs with AVX512 its convolutions are
        # ~4x faster in bf16, while the decoder's upsampling and the small heads are slower than in
        # fp32. On an AVX2-only CPU bf16 convolutions are a fallback, 20x slower (forward and
        # backward of 32 crops of 64 px: 33 s against 1.7 s, 2-core AMD EPYC): "auto" takes bf16
        # only where oneDNN runs it natively (and always on a GPU).
        if trunk_bf16 not in (True, False, "auto"):
            raise ValueError(f"trunk_bf16 must be true, false or auto, got {trunk_bf16!r}")
        self.trunk_bf16 = trunk_bf16
        trunk = ResNet18()
        if pretrained_path is not None:
            load_pretrained(trunk, pretrained_path)
        trunk.fc = nn.Identity()  # the classifier is unused; keep no dead parameters
        self.trunk = trunk
        self.feat_dim = feat_dim
        self.normalize = normalize
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.proj = nn.Linear(512, feat_dim)
        self.depth_decoder = DepthDecoder(feat_dim, decoder_width, depth_init) if depth_head else None

    def trunk_in_bf16(self, device_type: str) -> bool:
        """Whether the trunk runs under bf16 autocast on this device (``trunk_bf16`` resolved)."""
        if self.trunk_bf16 == "auto":
            return device_type != "cpu" or bf16_is_fast()
        return bool(self.trunk_bf16)

    def forward(self, rgb: Tensor, depth: bool = True) -> SceneEncoding:
        """``depth=False`` skips the depth decoder (sampling for evaluation needs only the feature)."""
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"expected rgb of shape (B, 3, H, W), got {tuple(rgb.shape)}")
        x = (rgb - self.mean) / self.std if self.normalize else rgb
        bf16 = self.trunk_in_bf16(rgb.device.type)
        with torch.autocast(device_type=rgb.device.type, dtype=torch.bfloat16, enabled=bf16):
            maps = self.trunk.features(x, return_all=True)
        if bf16:
            maps = {k: v.float() for k, v in maps.items()}
        feature = self.proj(torch.flatten(F.adaptive_avg_pool2d(maps["layer4"], 1), 1))
        pred = None
        if depth and self.depth_decoder is not None:
            pred = self.depth_decoder(maps, feature, tuple(rgb.shape[-2:]))
        return SceneEncoding(feature, pred)
