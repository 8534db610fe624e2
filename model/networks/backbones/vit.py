"""ViTPose-style plain ViT (the official U-HMR / HMR2.0 backbone), in plain torch.

Differences from a classification ViT, all kept because official weights depend on them
(reference §2.2):
- the patch conv is zero-padded by `patch_padding` (2): patch (i, j) covers rows
  16i-2 .. 16i+13, so the last 2 rows/columns of the input are never seen;
- ``pos_embed`` has one extra slot (index 0, a cls slot without a cls token) that is *added to
  every patch token* along with that patch's own slot;
- LayerNorm eps 1e-6 and a final ``last_norm``; the output is the token grid as a feature map.
Parameter names follow ViTPose (``patch_embed.proj``, ``blocks.i.attn.qkv``, ``last_norm``).
"""

import torch
import torch.nn.functional as F
from torch import nn

from model.config import ViTConfig
from model.networks.errors import InputShapeError, NetworkConfigError

_LN_EPS = 1e-6


class DropPath(nn.Module):
    """Stochastic depth: drop a sample's residual branch with probability p (train mode only)."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(keep)
        return x * mask / keep


class PatchEmbed(nn.Module):
    """(N, 3, H, W) -> (N, P, D) tokens through a strided, zero-padded conv."""

    def __init__(self, embed_dim: int, patch_size: int, padding: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size,
                              padding=padding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.proj(x).flatten(2).transpose(1, 2)  # (N, Hp*Wp, D)
        return result


class Attention(nn.Module):
    """Multi-head self-attention with a fused, biased qkv projection."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=True)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, t, d = x.shape
        qkv = self.qkv(x).reshape(n, t, 3, self.num_heads, d // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # (N, heads, T, d_head) each
        out = F.scaled_dot_product_attention(q, k, v)
        result: torch.Tensor = self.proj(out.transpose(1, 2).reshape(n, t, d))
        return result


class Mlp(nn.Module):
    """Linear -> GELU -> Linear."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.fc2(self.act(self.fc1(x)))
        return result


class Block(nn.Module):
    """Pre-norm transformer block: x + attn(LN(x)), then x + mlp(LN(x))."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, drop_path: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=_LN_EPS)
        self.attn = Attention(dim, num_heads)
        self.drop_path = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim, eps=_LN_EPS)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.drop_path(self.attn(self.norm1(x)))
        result: torch.Tensor = x + self.drop_path(self.mlp(self.norm2(x)))
        return result


def patch_grid(height: int, width: int, patch_size: int, padding: int) -> tuple[int, int]:
    """The (Hp, Wp) token grid of a padded patch conv on a (height, width) image."""
    return ((height + 2 * padding - patch_size) // patch_size + 1,
            (width + 2 * padding - patch_size) // patch_size + 1)


class ViT(nn.Module):
    """Image (N, 3, H, W) -> feature map (N, D, Hp, Wp).

    Args:
        config: sizes (see `model.config.VIT_SIZES`).
        image_hw: the (H, W) the ViT reads, pixels; it fixes the length of ``pos_embed``.
            U-HMR passes the central 3/4 columns of its square crop, e.g. (256, 192).
    """

    def __init__(self, config: ViTConfig, image_hw: tuple[int, int]) -> None:
        super().__init__()
        if config.embed_dim % config.num_heads:
            raise NetworkConfigError(
                f"ViT embed_dim {config.embed_dim} is not divisible by num_heads "
                f"{config.num_heads}")
        self.image_hw = image_hw
        self.grid = patch_grid(*image_hw, config.patch_size, config.patch_padding)
        if min(self.grid) < 1:
            raise NetworkConfigError(f"a {image_hw} image is smaller than one ViT patch")
        d = config.embed_dim
        self.out_channels = d
        self.patch_embed = PatchEmbed(d, config.patch_size, config.patch_padding)
        self.pos_embed = nn.Parameter(torch.zeros(1, self.grid[0] * self.grid[1] + 1, d))
        steps = max(config.depth - 1, 1)  # linear 0 .. drop_path_rate over the blocks
        rates = [config.drop_path_rate * i / steps for i in range(config.depth)]
        self.blocks = nn.ModuleList(
            [Block(d, config.num_heads, config.mlp_ratio, rate) for rate in rates])
        self.last_norm = nn.LayerNorm(d, eps=_LN_EPS)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def feature_size(self, height: int, width: int) -> tuple[int, int]:
        """The (h, w) of the feature map; only `image_hw` is accepted."""
        return self.grid

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) with (H, W) == image_hw -> (N, D, Hp, Wp)."""
        if tuple(x.shape[-2:]) != self.image_hw:
            raise InputShapeError(
                f"this ViT reads {self.image_hw[0]}x{self.image_hw[1]} images, got "
                f"{x.shape[-2]}x{x.shape[-1]}")
        tokens = self.patch_embed(x)  # (N, P, D)
        # every token gets its own slot plus the extra slot 0 (ViTPose)
        tokens = tokens + self.pos_embed[:, 1:] + self.pos_embed[:, :1]
        for block in self.blocks:
            tokens = block(tokens)
        tokens = self.last_norm(tokens)
        n, _, d = tokens.shape
        result: torch.Tensor = tokens.transpose(1, 2).reshape(n, d, *self.grid)
        return result
