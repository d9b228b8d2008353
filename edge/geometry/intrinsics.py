"""Pinhole camera intrinsics, from a field of view or as the RealSense SDK reports them.

Convention (OpenCV / librealsense): the ray through pixel index (u, v) has direction
((u - cx) / fx, (v - cy) / fy, 1). So a centred camera has cx = (width - 1) / 2, which is also
what Habitat's pixel-centre rays give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"intrinsics: image size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre; fx spans the full image edge to edge."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"intrinsics: hfov_deg must be in (0, 180), got {hfov_deg}")
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_realsense(
        cls, width: int, height: int, fx: float, fy: float, ppx: float, ppy: float
    ) -> Intrinsics:
        """``rs.intrinsics`` fields: ppx/ppy are the principal point in pixels."""
        return cls(int(width), int(height), float(fx), float(fy), float(ppx), float(ppy))

    @property
    def hfov_deg(self) -> float:
        left, right = self.cx + 0.5, self.width - 0.5 - self.cx
        return math.degrees(math.atan(left / self.fx) + math.atan(right / self.fx))

    @property
    def vfov_deg(self) -> float:
        top, bottom = self.cy + 0.5, self.height - 0.5 - self.cy
        return math.degrees(math.atan(top / self.fy) + math.atan(bottom / self.fy))

    def downsampled(self, stride: int) -> Intrinsics:
        """Intrinsics of ``image[::stride, ::stride]`` (pixel centres kept, not re-centred)."""
        if stride < 1:
            raise ValueError(f"intrinsics: stride must be >= 1, got {stride}")
        if stride == 1:
            return self
        w = -(-self.width // stride)
        h = -(-self.height // stride)
        # Pixel k of the strided image is pixel k*stride of the original: u' = u / stride.
        return Intrinsics(w, h, self.fx / stride, self.fy / stride, self.cx / stride, self.cy / stride)
