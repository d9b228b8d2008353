"""CLIP and MobileSAM preprocessing by hand: sizes, crop offsets, padding and normalisation
constants (the YOLO letterbox is checked in test_perception_decode.py)."""

from __future__ import annotations

import numpy as np
import pytest

from edge.perception.preprocess import clip_image, clip_resize_shape, sam_image, sam_resize_shape

D455 = (240, 424)  # (h, w) of the robot's colour frame


def _constant(hw: tuple[int, int], value: int) -> np.ndarray:
    return np.full((*hw, 3), value, np.uint8)


def _unnormalise_clip(out: np.ndarray) -> np.ndarray:
    """Back to 0..255 pixel values (CHW)."""
    mean = np.array([0.48145466, 0.4578275, 0.40821073])[:, None, None]
    std = np.array([0.26862954, 0.26130258, 0.27577711])[:, None, None]
    return (out * std + mean) * 255.0


# --- CLIP --------------------------------------------------------------------------------------


def test_clip_resize_truncates_the_long_side_as_torchvision_does():
    # Resize(224): short side 224, long side int(224 * long / short)
    assert clip_resize_shape(*D455) == (224, 395)  # 224 * 424 / 240 = 395.73 -> 395 (not 396)
    assert clip_resize_shape(424, 240) == (395, 224)  # portrait: the same, transposed
    assert clip_resize_shape(480, 640) == (224, 298)  # 298.67 -> 298
    assert clip_resize_shape(60, 60) == (224, 224)
    assert clip_resize_shape(300, 224) == (300, 224)  # already 224 on the short side


def test_clip_constant_d455_frame_by_hand():
    out = clip_image(_constant(D455, 128))
    assert out.shape == (3, 224, 224) and out.dtype == np.float32
    assert np.stack([out]).shape == (1, 3, 224, 224)  # what Clip.embed_images feeds for one crop
    # (128/255 - mean) / std:  R (0.501961 - 0.481455) / 0.268630 = 0.076336
    #                          G (0.501961 - 0.457828) / 0.261303 = 0.168897
    #                          B (0.501961 - 0.408211) / 0.275777 = 0.339949
    for channel, value in enumerate((0.076336, 0.168897, 0.339949)):
        assert np.allclose(out[channel], value, atol=2e-6)


@pytest.mark.parametrize(
    ("h", "w", "top", "left"),
    [
        (224, 300, 0, 38),  # (300 - 224) / 2 = 38
        (300, 224, 38, 0),
        (224, 225, 0, 0),  # 0.5 rounds to even, as torchvision's int(round(...))
        (224, 227, 0, 2),  # 1.5 -> 2
    ],
)
def test_clip_centre_crop_offsets(h, w, top, left):
    # Short side already 224: no resize, so the crop is exact. One bright row and column mark
    # where the crop must start.
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[top, :] = 255
    rgb[:, left] = 255
    px = _unnormalise_clip(clip_image(rgb))[0]
    assert np.allclose(px[0, :], 255, atol=1e-3) and np.allclose(px[:, 0], 255, atol=1e-3)
    assert np.allclose(px[1:, 1:], 0, atol=1e-3)


def test_clip_resize_then_crop_of_the_d455_frame_on_a_ramp():
    # A horizontal ramp (pixel value = source column) resized to 395 x 224, then cropped from
    # column round((395 - 224) / 2) = 86: output column j samples source column
    # (86 + j + 0.5) * 424 / 395 - 0.5 (cv2's pixel-centre mapping; bicubic keeps a ramp to
    # within 0.05). A 396-wide resize (rounding) is off by 0.23 to 0.88 of a column.
    ramp = np.broadcast_to(np.arange(424, dtype=np.float32)[None, :, None], (*D455, 3)).copy()
    px = _unnormalise_clip(clip_image(ramp))
    expected = (86 + np.arange(224) + 0.5) * 424 / 395 - 0.5
    for channel in range(3):
        assert np.abs(px[channel] - expected[None, :]).max() < 0.1


def test_clip_shrinking_keeps_fine_detail_as_pils_antialiasing_does():
    # One-pixel lines every 4 columns, shrunk 4x: PIL's antialiased bicubic gives a grey of mean
    # 63.96 (45..74); cv2's plain INTER_CUBIC samples between the lines and gives 0 everywhere.
    rgb = np.zeros((896, 896, 3), np.uint8)
    rgb[:, ::4] = 255
    px = _unnormalise_clip(clip_image(rgb))
    assert px.mean() == pytest.approx(255 / 4, abs=1.0)
    assert px.min() > 40


# --- MobileSAM ---------------------------------------------------------------------------------


def test_sam_resize_of_the_d455_frame_by_hand():
    # scale 1024 / 424 = 2.41509: h = int(240 * 2.41509 + 0.5) = int(580.12) = 580, w = 1024
    assert sam_resize_shape(*D455) == (580, 1024)
    assert sam_resize_shape(424, 240) == (1024, 580)
    assert sam_resize_shape(1024, 1024) == (1024, 1024)


def test_sam_constant_d455_frame_pads_bottom_with_zeros_by_hand():
    blob, hw = sam_image(_constant(D455, 200))
    assert blob.shape == (1, 3, 1024, 1024) and blob.dtype == np.float32
    assert hw == (580, 1024)
    # (200 - mean) / std:  R (200 - 123.675) / 58.395 = 1.307047
    #                      G (200 - 116.28) / 57.12 = 1.465686
    #                      B (200 - 103.53) / 57.375 = 1.681394
    for channel, value in enumerate((1.307047, 1.465686, 1.681394)):
        assert np.allclose(blob[0, channel, :580, :], value, atol=2e-6)
    assert not blob[0, :, 580:, :].any()  # padding below the content is zero


def test_sam_portrait_frame_pads_right_with_zeros():
    blob, hw = sam_image(_constant((424, 240), 200))
    assert hw == (1024, 580)
    assert np.allclose(blob[0, 0, :, :580], 1.307047, atol=2e-6)
    assert not blob[0, :, :, 580:].any()


def test_sam_content_starts_at_the_top_left_corner():
    # A frame whose left half is white: the content is not shifted (no centring, no border).
    rgb = np.zeros((*D455, 3), np.uint8)
    rgb[:, :212] = 255
    blob, _ = sam_image(rgb)
    white = (255 - 123.675) / 58.395  # 2.249765
    black = -123.675 / 58.395  # -2.117904
    assert np.allclose(blob[0, 0, :580, :500], white, atol=1e-5)
    assert np.allclose(blob[0, 0, :580, 524:], black, atol=1e-5)
