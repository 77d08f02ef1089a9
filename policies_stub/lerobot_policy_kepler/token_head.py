"""`TokenHead`: action-chunk queries that attend to the frozen Kepler tokens (ACT's decoder, without the VAE).

A pooled z_v is one vector; the M query outputs it is the mean of keep what each query found in the frame,
and learned-query attention over frozen tokens is how HPT, Voltron and Theia's policies read an encoder.

    memory  = [Linear(LayerNorm(tokens)); Linear(state)] + type/position embedding   # [B, M (+1), w]
    actions = Linear(Decoder(queries, memory))                                       # [B, chunk_size, action_dim]

The decoder is pre-norm (self-attention among the `chunk_size` queries, cross-attention to the memory, an MLP);
there is no encoder over the memory and no latent style variable: the loss is L1 on the chunk.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class TokenHead(nn.Module):
    def __init__(self, *, num_tokens: int, token_dim: int, state_dim: int, action_dim: int, chunk_size: int,
                 dim_model: int, n_heads: int, n_decoder_layers: int, dim_feedforward: int, dropout: float):
        """`state_dim=0`: no state token (the policy sees only the camera)."""
        super().__init__()
        self.to_memory = nn.Sequential(nn.LayerNorm(token_dim), nn.Linear(token_dim, dim_model))
        self.state_to_memory = nn.Linear(state_dim, dim_model) if state_dim else None
        # One learned embedding per memory slot: it tells the M Kepler tokens and the state token apart.
        self.memory_embed = nn.Parameter(torch.randn(num_tokens + bool(state_dim), dim_model) * 0.02)
        self.queries = nn.Parameter(torch.randn(chunk_size, dim_model) * 0.02)  # one per future step
        layer = nn.TransformerDecoderLayer(dim_model, n_heads, dim_feedforward, dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, n_decoder_layers, norm=nn.LayerNorm(dim_model))
        self.to_action = nn.Linear(dim_model, action_dim)

    def forward(self, tokens: Tensor, state: Tensor | None = None) -> Tensor:
        """tokens [B, M, d], state [B, S] (or None when built without one) -> [B, chunk_size, action_dim]."""
        memory = self.to_memory(tokens)
        if self.state_to_memory is not None:
            memory = torch.cat([memory, self.state_to_memory(state.to(memory.dtype))[:, None]], dim=1)
        memory = memory + self.memory_embed
        queries = self.queries.expand(len(tokens), -1, -1)
        return self.to_action(self.decoder(queries, memory))
