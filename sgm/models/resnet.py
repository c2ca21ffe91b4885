"""ResNet-18 with parameter and buffer names identical to torchvision's ``resnet18``.

torchvision cannot be imported next to the project's torch build (see
``shared/reference/ecosystem.md``), so the network lives here. Its ``state_dict`` keys and
shapes match ``torchvision.models.resnet18()`` exactly (``conv1``, ``bn1``, ``layer1..4`` of
``BasicBlock`` s with ``conv1, bn1, conv2, bn2, downsample.0/.1``, ``fc``), so a user's LOCAL
ImageNet state-dict file loads with ``load_state_dict(strict=True)`` via :func:`load_pretrained`.
Nothing here downloads weights.

ImageNet weights expect RGB in [0, 1] normalised by :data:`IMAGENET_MEAN` / :data:`IMAGENET_STD`
(the scene encoder does that normalisation).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor, nn

from sgm.safe_load import load as safe_load

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual; ``downsample`` (1x1 conv + BN) when shape changes."""

    expansion = 1

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = _conv3x3(cin, cout, stride)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(cout, cout)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, kernel_size=1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet-18 (He et al. 2016), torchvision layout.

    ``forward(x)`` returns class logits (B, num_classes); :meth:`features` returns the layer4
    map (B, 512, ceil(H/32), ceil(W/32)), or with ``return_all=True`` a dict of the maps
    ``stem`` (after conv1/bn1/relu, stride 2, 64 ch), ``layer1`` (stride 4, 64), ``layer2``
    (stride 8, 128), ``layer3`` (stride 16, 256), ``layer4`` (stride 32, 512).
    """

    def __init__(self, num_classes: int = 1000):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(64, 64, stride=1)
        self.layer2 = self._make_layer(64, 128, stride=2)
        self.layer3 = self._make_layer(128, 256, stride=2)
        self.layer4 = self._make_layer(256, 512, stride=2)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512, num_classes)
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    @staticmethod
    def _make_layer(cin: int, cout: int, stride: int) -> nn.Sequential:
        return nn.Sequential(BasicBlock(cin, cout, stride), BasicBlock(cout, cout, 1))

    def features(self, x: Tensor, return_all: bool = False) -> Tensor | dict[str, Tensor]:
        stem = self.relu(self.bn1(self.conv1(x)))
        l1 = self.layer1(self.maxpool(stem))
        l2 = self.layer2(l1)
        l3 = self.layer3(l2)
        l4 = self.layer4(l3)
        if return_all:
            return {"stem": stem, "layer1": l1, "layer2": l2, "layer3": l3, "layer4": l4}
        return l4

    def forward(self, x: Tensor) -> Tensor:
        return self.fc(torch.flatten(self.avgpool(self.features(x)), 1))


def load_pretrained(model: nn.Module, path: str | os.PathLike) -> nn.Module:
    """Load a LOCAL torchvision-format ResNet-18 state dict into ``model`` (strict).

    Accepts a file holding the state dict itself or a dict with a ``"state_dict"`` entry.
    Raises FileNotFoundError when the file is missing (no download is ever attempted) and
    RuntimeError (from ``load_state_dict``) when keys or shapes differ.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise FileNotFoundError(
            f"pretrained ResNet-18 weights not found at {str(p)!r}: place a torchvision "
            "resnet18 ImageNet state dict there (e.g. resnet18-f37072fd.pth); nothing is downloaded"
        )
    state = safe_load(p)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    model.load_state_dict(state, strict=True)
    return model
