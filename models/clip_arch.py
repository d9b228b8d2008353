"""CLIP ViT-B/32 in plain torch, for export only (the runtime never imports torch).

The architecture of Radford et al. 2021 as released: a 12-layer, 768-wide vision transformer on
32 px patches of a 224 px image, a 12-layer, 512-wide causal text transformer over 77 BPE tokens,
both projected to 512. Parameter names follow OpenAI's release (``visual.conv1.weight``,
``transformer.resblocks.0.attn.in_proj_weight``, ``text_projection``...), so their state dict
(the ``ViT-B-32.pt`` TorchScript archive, or open_clip's ``openai`` weights) loads unchanged.

``source`` picks the MLP activation the weights were trained with: OpenAI's release uses QuickGELU,
open_clip's LAION models plain GELU. Both state dicts have the same names and shapes and load
strictly into either, so the source must be said (``--clip-source``), never guessed: the wrong
activation gives wrong features for detection, matching and relevance alike.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn


class LayerNorm(nn.LayerNorm):
    """Computed in float32 whatever the input dtype (as the release does)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.float()).type(x.dtype)


class QuickGELU(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


ACTIVATIONS = {"openai": QuickGELU, "laion": nn.GELU}


class ResidualAttentionBlock(nn.Module):
    def __init__(self, width: int, heads: int, causal: bool, context: int, source: str = "openai"):
        super().__init__()
        self.attn = nn.MultiheadAttention(width, heads)
        self.ln_1 = LayerNorm(width)
        self.mlp = nn.Sequential(
            OrderedDict(
                [
                    ("c_fc", nn.Linear(width, width * 4)),
                    ("gelu", ACTIVATIONS[source]()),
                    ("c_proj", nn.Linear(width * 4, width)),
                ]
            )
        )
        self.ln_2 = LayerNorm(width)
        mask = torch.full((context, context), float("-inf")).triu_(1) if causal else None
        self.register_buffer("attn_mask", mask, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (L, B, C)
        mask = None if self.attn_mask is None else self.attn_mask[: x.shape[0], : x.shape[0]].to(x.dtype)
        h = self.ln_1(x)
        x = x + self.attn(h, h, h, need_weights=False, attn_mask=mask)[0]
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    def __init__(
        self, width: int, layers: int, heads: int, causal: bool = False, context: int = 77, source="openai"
    ):
        super().__init__()
        self.resblocks = nn.Sequential(
            *[ResidualAttentionBlock(width, heads, causal, context, source) for _ in range(layers)]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.resblocks(x)


class VisionTransformer(nn.Module):
    def __init__(
        self, resolution=224, patch=32, width=768, layers=12, heads=12, output_dim=512, source="openai"
    ):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, kernel_size=patch, stride=patch, bias=False)
        scale = width**-0.5
        self.class_embedding = nn.Parameter(scale * torch.randn(width))
        self.positional_embedding = nn.Parameter(scale * torch.randn((resolution // patch) ** 2 + 1, width))
        self.ln_pre = LayerNorm(width)
        self.transformer = Transformer(width, layers, heads, source=source)
        self.ln_post = LayerNorm(width)
        self.proj = nn.Parameter(scale * torch.randn(width, output_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)  # (B, width, 7, 7)
        x = x.flatten(2).transpose(1, 2)  # (B, 49, width)
        cls = self.class_embedding.to(x.dtype).expand(x.shape[0], 1, -1)
        x = torch.cat([cls, x], dim=1) + self.positional_embedding.to(x.dtype)
        x = self.ln_pre(x).permute(1, 0, 2)
        x = self.transformer(x).permute(1, 0, 2)
        return self.ln_post(x[:, 0, :]) @ self.proj


class CLIP(nn.Module):
    """ViT-B/32 by default; ``encode_image`` and ``encode_text`` return unnormalised embeddings."""

    def __init__(
        self,
        embed_dim=512,
        image_resolution=224,
        vision_layers=12,
        vision_width=768,
        vision_patch_size=32,
        context_length=77,
        vocab_size=49408,
        transformer_width=512,
        transformer_heads=8,
        transformer_layers=12,
        source="openai",
    ):
        super().__init__()
        if source not in ACTIVATIONS:
            raise ValueError(f"CLIP source {source!r}: expected one of {', '.join(ACTIVATIONS)}")
        self.source = source
        self.context_length = context_length
        self.visual = VisionTransformer(
            image_resolution,
            vision_patch_size,
            vision_width,
            vision_layers,
            vision_width // 64,
            embed_dim,
            source,
        )
        self.transformer = Transformer(
            transformer_width, transformer_layers, transformer_heads, True, context_length, source
        )
        self.vocab_size = vocab_size
        self.token_embedding = nn.Embedding(vocab_size, transformer_width)
        self.positional_embedding = nn.Parameter(torch.empty(context_length, transformer_width))
        self.ln_final = LayerNorm(transformer_width)
        self.text_projection = nn.Parameter(torch.empty(transformer_width, embed_dim))
        self.logit_scale = nn.Parameter(torch.ones([]) * 4.6052)
        self.initialize_parameters()

    def initialize_parameters(self) -> None:
        """The release's initialisation (what --random-init gets)."""
        nn.init.normal_(self.token_embedding.weight, std=0.02)
        nn.init.normal_(self.positional_embedding, std=0.01)
        width = self.transformer.resblocks[0].attn.embed_dim
        layers = len(self.transformer.resblocks)
        proj_std = (width**-0.5) * ((2 * layers) ** -0.5)
        for block in self.transformer.resblocks:
            nn.init.normal_(block.attn.in_proj_weight, std=width**-0.5)
            nn.init.normal_(block.attn.out_proj.weight, std=proj_std)
            nn.init.normal_(block.mlp.c_fc.weight, std=(2 * width) ** -0.5)
            nn.init.normal_(block.mlp.c_proj.weight, std=proj_std)
        nn.init.normal_(self.text_projection, std=width**-0.5)

    def encode_image(self, image: torch.Tensor) -> torch.Tensor:
        return self.visual(image)

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        x = self.token_embedding(tokens) + self.positional_embedding
        x = self.transformer(x.permute(1, 0, 2)).permute(1, 0, 2)
        x = self.ln_final(x)
        # Pool at the end-of-text token: the largest id in every sequence.
        eot = tokens.argmax(dim=-1)
        return x[torch.arange(x.shape[0]), eot] @ self.text_projection


def load_clip(checkpoint: str | None, source: str = "openai", **sizes) -> CLIP:
    """A random-init model (``checkpoint`` None) or ViT-B/32 weights from ``source`` (openai: the
    release or open_clip's ``openai`` tag; laion: open_clip's LAION training). ``sizes``: a smaller
    architecture (tests)."""
    model = CLIP(source=source, **sizes)
    if checkpoint is None:
        return model.eval()
    try:
        state = torch.jit.load(checkpoint, map_location="cpu").state_dict()
    except RuntimeError:  # not TorchScript: a plain state dict
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
        state = state.get("state_dict", state)
    state = {k.removeprefix("module."): v for k, v in state.items()}
    for k in ("input_resolution", "context_length", "vocab_size"):
        state.pop(k, None)
    model.load_state_dict(state, strict=True)
    return model.float().eval()


class TextTower(nn.Module):
    def __init__(self, clip: CLIP):
        super().__init__()
        self.clip = clip

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.clip.encode_text(tokens)


class ImageTower(nn.Module):
    def __init__(self, clip: CLIP):
        super().__init__()
        self.clip = clip

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.clip.encode_image(image)
