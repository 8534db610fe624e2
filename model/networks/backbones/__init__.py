"""Per-view image encoders: ResNet-18/34/50 and the ViTPose-style ViT."""

from model.config import BackboneConfig
from model.networks.backbones.resnet import ResNet
from model.networks.backbones.vit import ViT
from model.networks.errors import NetworkConfigError


def vit_input_hw(image_size: int) -> tuple[int, int]:
    """The (H, W) a ViT reads from a square crop: its central 3/4 columns (256 -> 256x192)."""
    return image_size, image_size * 3 // 4


def vit_crop_columns(image_size: int) -> tuple[int, int]:
    """[start, stop) of the central columns a ViT reads (256 -> 32, 224, as the official code)."""
    width = vit_input_hw(image_size)[1]
    start = (image_size - width) // 2
    return start, start + width


def build_backbone(config: BackboneConfig, image_size: int) -> ResNet | ViT:
    """The encoder for square `image_size` crops (a ViT is sized for their central 3/4)."""
    if config.kind == "resnet":
        return ResNet(config.resnet)
    if config.kind == "vit":
        return ViT(config.vit, vit_input_hw(image_size))
    raise NetworkConfigError(f"unknown backbone kind {config.kind!r}; use 'resnet' or 'vit'")


__all__ = ["ResNet", "ViT", "build_backbone", "vit_crop_columns", "vit_input_hw"]
