"""ResNet-18/34/50 in plain torch, with torchvision's layout and parameter names.

The names (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0`` ...) are
torchvision's, so torchvision, SimpleBaselines and official U-HMR ResNet weights load as they are.
The stride of a bottleneck sits on its 3x3 conv (torchvision's "v1.5"), as in the official code.
There is no average pool and no ``fc``: the output is the layer4 feature map.
"""

import torch
from torch import nn

from model.config import ResNetConfig
from model.networks.errors import NetworkConfigError


def _conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


def _conv1x1(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual (ResNet-18/34)."""

    expansion = 1

    def __init__(self, in_ch: int, planes: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv3x3(in_ch, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        result: torch.Tensor = self.relu(out + identity)
        return result


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (strided) -> 1x1 (x4 channels) with a residual (ResNet-50)."""

    expansion = 4

    def __init__(self, in_ch: int, planes: int, stride: int = 1,
                 downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv1x1(in_ch, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = _conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = _conv1x1(planes, planes * self.expansion)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        result: torch.Tensor = self.relu(out + identity)
        return result


_LAYOUTS: dict[int, tuple[type[BasicBlock] | type[Bottleneck], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}


class ResNet(nn.Module):
    """Image -> layer4 feature map; total stride 32.

    Args:
        config: depth (18, 34, 50) and stem width (64 = torchvision).
    """

    def __init__(self, config: ResNetConfig) -> None:
        super().__init__()
        if config.depth not in _LAYOUTS:
            raise NetworkConfigError(
                f"ResNet depth {config.depth} is not supported; use one of {sorted(_LAYOUTS)}")
        if config.width < 1:
            raise NetworkConfigError(f"ResNet width must be positive, got {config.width}")
        block, counts = _LAYOUTS[config.depth]
        w = config.width
        self.conv1 = nn.Conv2d(3, w, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self._in_ch = w
        self.layer1 = self._make_layer(block, w, counts[0], stride=1)
        self.layer2 = self._make_layer(block, 2 * w, counts[1], stride=2)
        self.layer3 = self._make_layer(block, 4 * w, counts[2], stride=2)
        self.layer4 = self._make_layer(block, 8 * w, counts[3], stride=2)
        self.out_channels = 8 * w * block.expansion
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _make_layer(self, block: type[BasicBlock] | type[Bottleneck], planes: int, count: int,
                    stride: int) -> nn.Sequential:
        out_ch = planes * block.expansion
        downsample = None
        if stride != 1 or self._in_ch != out_ch:
            downsample = nn.Sequential(_conv1x1(self._in_ch, out_ch, stride),
                                       nn.BatchNorm2d(out_ch))
        layers = [block(self._in_ch, planes, stride, downsample)]
        self._in_ch = out_ch
        layers += [block(out_ch, planes) for _ in range(1, count)]
        return nn.Sequential(*layers)

    def feature_size(self, height: int, width: int) -> tuple[int, int]:
        """The (h, w) of the feature map for an input of (height, width) pixels."""
        def down(n: int) -> int:
            n = (n + 2 * 3 - 7) // 2 + 1  # conv1
            for _ in range(4):  # maxpool, layer2, layer3, layer4 (3x3, pad 1, stride 2)
                n = (n - 1) // 2 + 1
            return n
        return down(height), down(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) ImageNet-normalised -> (N, C, H/32, W/32) layer4 features."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        result: torch.Tensor = self.layer4(x)
        return result
