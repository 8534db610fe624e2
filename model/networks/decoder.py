"""AVF's transformer decoder: learnable query tokens attend to the tokens of all views.

The layer is the HMR2.0 / official U-HMR one (reference §2.4), pre-norm, in this order:

    x = x + SelfAttn(LN(x))
    x = x + CrossAttn(LN(x), context)      # the context is *not* normalised
    x = x + FF(LN(x))                       # Linear -> GELU -> Dropout -> Linear -> Dropout

with no final LayerNorm. Self-attention is kept even for a single query (it is then a linear
map of the token), so official weights compute the same function. Cross-attention ignores
context tokens whose ``context_mask`` is False (padded views).

The query is built as the official code builds it: a zero token of width 1 through
``token_embedding`` (Linear 1 -> D, so only its bias matters) plus the learned ``query_pos``.
"""

import torch
import torch.nn.functional as F
from torch import nn

from model.config import DecoderConfig


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, T, heads*d) -> (B, heads, T, d)."""
    b, t, _ = x.shape
    return x.reshape(b, t, heads, -1).transpose(1, 2)


def _merge_heads(x: torch.Tensor) -> torch.Tensor:
    """(B, heads, T, d) -> (B, T, heads*d)."""
    b, _, t, _ = x.shape
    return x.transpose(1, 2).reshape(b, t, -1)


class SelfAttention(nn.Module):
    """Multi-head self-attention over the query tokens (fused qkv, no bias)."""

    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.dropout = dropout
        self.to_qkv = nn.Linear(dim, 3 * heads * dim_head, bias=False)
        self.to_out = nn.Linear(heads * dim_head, dim)
        self.out_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        q, k, v = (_split_heads(t, self.heads) for t in self.to_qkv(x).chunk(3, dim=-1))
        out = F.scaled_dot_product_attention(
            q, k, v, dropout_p=self.dropout if self.training else 0.0)
        result: torch.Tensor = self.out_dropout(self.to_out(_merge_heads(out)))
        return result


class CrossAttention(nn.Module):
    """Multi-head attention from the query tokens to the context tokens, with a key mask."""

    def __init__(self, dim: int, context_dim: int, heads: int, dim_head: int,
                 dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.dropout = dropout
        self.to_q = nn.Linear(dim, heads * dim_head, bias=False)
        self.to_kv = nn.Linear(context_dim, 2 * heads * dim_head, bias=False)
        self.to_out = nn.Linear(heads * dim_head, dim)
        self.out_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor,
                context_mask: torch.Tensor | None) -> torch.Tensor:
        q = _split_heads(self.to_q(x), self.heads)
        k, v = (_split_heads(t, self.heads) for t in self.to_kv(context).chunk(2, dim=-1))
        mask = None if context_mask is None else context_mask[:, None, None, :]  # (B,1,1,T)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        result: torch.Tensor = self.out_dropout(self.to_out(_merge_heads(out)))
        return result


class FeedForward(nn.Module):
    """Linear -> GELU -> Dropout -> Linear -> Dropout."""

    def __init__(self, dim: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.dropout(self.fc2(self.dropout(F.gelu(self.fc1(x)))))
        return result


class DecoderLayer(nn.Module):
    """Pre-norm self-attention, cross-attention and feed-forward, each with a residual."""

    def __init__(self, config: DecoderConfig, context_dim: int) -> None:
        super().__init__()
        d = config.dim
        self.self_attn_norm = nn.LayerNorm(d)
        self.self_attn = SelfAttention(d, config.heads, config.dim_head, config.dropout)
        self.cross_attn_norm = nn.LayerNorm(d)
        self.cross_attn = CrossAttention(d, context_dim, config.heads, config.dim_head,
                                         config.dropout)
        self.ff_norm = nn.LayerNorm(d)
        self.ff = FeedForward(d, config.mlp_dim, config.dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor,
                context_mask: torch.Tensor | None) -> torch.Tensor:
        x = x + self.self_attn(self.self_attn_norm(x))
        x = x + self.cross_attn(self.cross_attn_norm(x), context, context_mask)
        result: torch.Tensor = x + self.ff(self.ff_norm(x))
        return result


class TransformerDecoder(nn.Module):
    """`num_queries` learned query tokens -> attend to a context -> (B, num_queries, D).

    Args:
        config: sizes.
        context_dim: width of the context tokens (the backbone's channels).
        num_queries: query tokens (1 for U-HMR's single SMPL query).
    """

    def __init__(self, config: DecoderConfig, context_dim: int, num_queries: int = 1) -> None:
        super().__init__()
        self.num_queries = num_queries
        self.token_embedding = nn.Linear(1, config.dim)
        self.query_pos = nn.Parameter(torch.randn(1, num_queries, config.dim))
        self.layers = nn.ModuleList(
            [DecoderLayer(config, context_dim) for _ in range(config.depth)])

    def queries(self, batch_size: int) -> torch.Tensor:
        """(B, num_queries, D): the zero token through ``token_embedding`` plus ``query_pos``."""
        w = self.token_embedding.weight
        zero = w.new_zeros(batch_size, self.num_queries, 1)
        result: torch.Tensor = self.token_embedding(zero) + self.query_pos
        return result

    def forward(self, context: torch.Tensor,
                context_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Decode.

        Args:
            context: (B, T, C) tokens of all views.
            context_mask: (B, T) bool, False for tokens to ignore (padded views); every
                sample needs at least one True.

        Returns:
            (B, num_queries, D) updated query tokens.
        """
        x = self.queries(context.shape[0])
        for layer in self.layers:
            x = layer(x, context, context_mask)
        return x
