"""MobileSAM's prompt encoder + mask decoder as one exportable module (export only; torch).

The ONNX signature is the one SAM's and MobileSAM's own ``export_onnx_model.py`` produce, so a
user's official decoder file and ours load through the same runtime code:

    image_embeddings (1, 256, 64, 64), point_coords (1, N, 2) in the 1024-resized frame,
    point_labels (1, N) (1 fg, 0 bg, 2/3 box corners, -1 padding), mask_input (1, 1, 256, 256),
    has_mask_input (1,), orig_im_size (2,) float [H, W]
    -> masks (1, 1, H, W) logits at the original size, iou_predictions (1, 1),
       low_res_masks (1, 1, 256, 256)

One mask comes back: the first mask token, SAM's single-mask output, which is what a box prompt
asks for (``multimask_output=False``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class _LayerNorm2d(nn.Module):
    """The same channel LayerNorm as SAM's LayerNorm2d, with the normalised shape a constant: the
    original passes ``x.shape[1:2]``, which the TorchScript exporter cannot turn into an attribute."""

    def __init__(self, ln: nn.Module):
        super().__init__()
        self.weight, self.bias, self.eps = ln.weight, ln.bias, ln.eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.layer_norm(x.permute(0, 2, 3, 1), (self.weight.shape[0],), self.weight, self.bias, self.eps)
        return y.permute(0, 3, 1, 2)


def _static_layernorms(module: nn.Module) -> None:
    for name, child in module.named_children():
        if type(child).__name__ == "LayerNorm2d":
            setattr(module, name, _LayerNorm2d(child))
        else:
            _static_layernorms(child)


class SamPromptDecoder(nn.Module):
    def __init__(self, sam, image_size: int = 1024):
        super().__init__()
        _static_layernorms(sam.prompt_encoder)
        _static_layernorms(sam.mask_decoder)
        self.prompt = sam.prompt_encoder
        self.decoder = sam.mask_decoder
        self.image_size = image_size

    def _points(self, coords: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Positional encoding of each point plus its label's learned embedding (padding: its own)."""
        pe = self.prompt.pe_layer._pe_encoding((coords + 0.5) / self.image_size)
        labels = labels.unsqueeze(-1)
        emb = pe * (labels != -1).to(pe.dtype) + self.prompt.not_a_point_embed.weight * (labels == -1).to(
            pe.dtype
        )
        for k, table in enumerate(self.prompt.point_embeddings):
            emb = emb + table.weight * (labels == k).to(pe.dtype)
        return emb

    def _dense(self, mask_input: torch.Tensor, has_mask: torch.Tensor) -> torch.Tensor:
        no_mask = self.prompt.no_mask_embed.weight.reshape(1, -1, 1, 1)
        return has_mask * self.prompt.mask_downscaling(mask_input) + (1 - has_mask) * no_mask

    def _to_frame(self, masks: torch.Tensor, orig_hw: torch.Tensor) -> torch.Tensor:
        """Low-res logits -> the padded 1024 square -> crop the padding -> the original size."""
        masks = F.interpolate(
            masks, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False
        )
        scale = self.image_size / torch.max(orig_hw)
        pre = torch.floor(orig_hw * scale + 0.5).to(torch.int64)
        masks = masks[..., : pre[0], : pre[1]]
        hw = orig_hw.to(torch.int64)
        return F.interpolate(masks, size=(hw[0], hw[1]), mode="bilinear", align_corners=False)

    def forward(self, image_embeddings, point_coords, point_labels, mask_input, has_mask_input, orig_im_size):
        sparse = self._points(point_coords, point_labels)
        dense = self._dense(mask_input, has_mask_input)
        masks, iou = self.decoder.predict_masks(
            image_embeddings=image_embeddings,
            image_pe=self.prompt.get_dense_pe(),
            sparse_prompt_embeddings=sparse,
            dense_prompt_embeddings=dense,
        )
        masks, iou = masks[:, :1], iou[:, :1]
        return self._to_frame(masks, orig_im_size), iou, masks


class SamImageEncoder(nn.Module):
    """The TinyViT image encoder: preprocessed (1, 3, 1024, 1024) -> (1, 256, 64, 64)."""

    def __init__(self, sam):
        super().__init__()
        self.encoder = sam.image_encoder

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.encoder(image)
