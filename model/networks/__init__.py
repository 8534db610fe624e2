"""The U-HMR network: backbones, position embedding, decoder, heads, checkpoints."""

from model.networks.uhmr import UHMR, UHMROutput

__all__ = ["UHMR", "UHMROutput"]
