"""YOLO-World's detection head with a vocabulary of any size, for the ONNX export (torch only).

Ultralytics' ``WorldDetect.forward`` reshapes its output with ``self.no = nc + 4 * reg_max``, a
Python int that a trace bakes in: the exported graph then only runs with the traced number of
text features, and a smaller vocabulary has to be zero-padded, which changes the scores (the
text-guided neck still sees the zero slots). This forward computes the same thing with the class
count read off the tensors, so ``txt_feats`` (1, N, 512) stays dynamic and the graph gets exactly
the vocabulary, as Ultralytics' inference after ``set_classes(names)`` does.
"""

from __future__ import annotations

import types

import torch


def exact_vocab_forward(self, x: list[torch.Tensor], text: torch.Tensor) -> torch.Tensor:
    feats = list(x)
    for i in range(self.nl):
        x[i] = torch.cat((self.cv2[i](x[i]), self.cv4[i](self.cv3[i](x[i]), text)), 1)
    box_ch = self.reg_max * 4
    x_cat = torch.cat([xi.flatten(2) for xi in x], 2)  # (B, 4 reg_max + N, anchors)
    preds = {"boxes": x_cat[:, :box_ch], "scores": x_cat[:, box_ch:], "feats": feats}
    return self._inference(preds)


def make_exact(head) -> None:
    """Give this ``WorldDetect`` instance the dynamic-vocabulary forward (export mode)."""
    head.forward = types.MethodType(exact_vocab_forward, head)
