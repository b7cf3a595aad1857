"""Pinhole camera model (chapter Eq. 12-17) in Drake's camera convention.

Camera frame C: X right, Y down, Z forward (optical axis), metres. Pixel coordinates (u, v):
u to the right, v down, in pixels, with the image occupying the continuous rectangle
[0, width) x [0, height). Normalized coordinates are x = X/Z, y = Y/Z, and
u = fx x + cx, v = fy y + cy (no skew, no distortion).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from vision._checks import as_array, check_finite_scalar, check_positive_scalar
from vision.errors import NonFiniteInputError, VisionError
from vision.interaction import interaction_matrix, interaction_matrix_normalized
from vision.transforms import invert_pose, transform_points

__all__ = ["PinholeCamera", "interaction_matrix", "interaction_matrix_normalized"]


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics: focal lengths fx, fy and principal point cx, cy in px; image size in px."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            object.__setattr__(self, name, check_positive_scalar(getattr(self, name), name))
        for name in ("cx", "cy"):
            object.__setattr__(self, name, check_finite_scalar(getattr(self, name), name))
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v <= 0:
                raise VisionError(f"{name}: must be a positive integer number of pixels, got {v!r}")
            object.__setattr__(self, name, int(v))
        if not np.all(np.isfinite(self.K_inv)):
            raise VisionError(
                f"intrinsics fx={self.fx:g}, fy={self.fy:g}, cx={self.cx:g}, cy={self.cy:g}: "
                "K is not invertible in floating point (K^-1 overflows)"
            )

    @classmethod
    def from_fov(cls, fov_y_rad: float, width: int, height: int) -> PinholeCamera:
        """Square pixels with vertical field of view ``fov_y_rad`` and centred principal point.

        fy = fx = (height / 2) / tan(fov_y / 2), cx = width / 2, cy = height / 2 (as Drake's
        ``CameraInfo(width, height, fov_y)``).
        """
        fov = check_positive_scalar(fov_y_rad, "fov_y_rad")
        if fov >= np.pi:
            raise VisionError(f"fov_y_rad: must be in (0, pi), got {fov}")
        if isinstance(height, bool) or not isinstance(height, numbers.Integral) or height <= 0:
            raise VisionError(
                f"height: must be a positive integer number of pixels, got {height!r}"
            )
        f = 0.5 * height / np.tan(0.5 * fov)
        return cls(f, f, 0.5 * width, 0.5 * height, width, height)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K_inv(self) -> np.ndarray:
        """Inverse of :attr:`K` (closed form)."""
        return np.array(
            [
                [1.0 / self.fx, 0.0, -self.cx / self.fx],
                [0.0, 1.0 / self.fy, -self.cy / self.fy],
                [0.0, 0.0, 1.0],
            ]
        )

    # Read-only constants of the per-frame paths, made once per camera (a fresh K costs a
    # nested-list conversion, a tuple operand a conversion per call).
    @cached_property
    def K_readonly(self) -> np.ndarray:
        """:attr:`K` (3, 3), made once and read-only."""
        return _read_only(self.K)

    @cached_property
    def focal_xy(self) -> np.ndarray:
        """(fx, fy) (2,) px, read-only."""
        return _read_only(np.array([self.fx, self.fy]))

    @cached_property
    def principal_xy(self) -> np.ndarray:
        """(cx, cy) (2,) px, read-only."""
        return _read_only(np.array([self.cx, self.cy]))

    def projection_matrix(self, X_WC: np.ndarray) -> np.ndarray:
        """3x4 projection matrix P = K [R_CW | p_CW] of a camera at pose X_WC (world W)."""
        X_CW = invert_pose(X_WC)
        return self.K @ X_CW[:3, :]

    def project(self, p_CP: np.ndarray, min_depth: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points p_CP (..., N, 3) m -> (uv (..., N, 2) px, Z (..., N) m).

        The division uses max(Z, min_depth), so uv stays finite for points behind the camera;
        use :meth:`in_front` / :meth:`visible` on the returned Z to discard them.
        """
        p = as_array(p_CP, "p_CP", tail=(3,))
        min_depth = check_positive_scalar(min_depth, "min_depth")
        Z = p[..., 2]
        d = np.maximum(Z, min_depth)
        u = self.fx * p[..., 0] / d + self.cx
        v = self.fy * p[..., 1] / d + self.cy
        uv = np.stack([u, v], axis=-1)
        if not np.all(np.isfinite(uv)):
            raise NonFiniteInputError("p_CP: coordinates too large, projection overflowed")
        return uv, Z.copy()

    def project_world(
        self, X_WC: np.ndarray, p_WP: np.ndarray, min_depth: float = 1e-6
    ) -> tuple[np.ndarray, np.ndarray]:
        """Project world points p_WP (..., 3) seen from a camera at X_WC; see :meth:`project`."""
        return self.project(transform_points(invert_pose(X_WC), p_WP), min_depth)

    @staticmethod
    def in_front(Z: np.ndarray, min_depth: float = 1e-6) -> np.ndarray:
        """Boolean mask Z > min_depth (point strictly in front of the camera)."""
        Z = as_array(Z, "Z")
        return Z > check_positive_scalar(min_depth, "min_depth")

    def in_view(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Mask of pixels inside [m, width - m) x [m, height - m), m = margin_px (may be < 0)."""
        uv = as_array(uv, "uv", tail=(2,))
        m = float(margin_px)
        if not np.isfinite(m):
            raise NonFiniteInputError(f"margin_px: must be finite, got {m}")
        u, v = uv[..., 0], uv[..., 1]
        return (u >= m) & (u < self.width - m) & (v >= m) & (v < self.height - m)

    def visible(
        self, uv: np.ndarray, Z: np.ndarray, min_depth: float = 1e-6, margin_px: float = 0.0
    ) -> np.ndarray:
        """Mask of points both in front of the camera and inside the image."""
        return self.in_front(Z, min_depth) & self.in_view(uv, margin_px)

    def to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> normalized image coordinates xy = ((u - cx)/fx, (v - cy)/fy)."""
        uv = as_array(uv, "uv", tail=(2,))
        return np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], -1)

    def to_normalized_unchecked(self, uv: np.ndarray) -> np.ndarray:
        """to_normalized for finite uv (..., 2) px without the checks (the per-frame path;
        the same arithmetic)."""
        return (uv - self.principal_xy) / self.focal_xy

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Normalized coordinates (..., 2) -> pixels uv = (fx x + cx, fy y + cy)."""
        xy = as_array(xy, "xy", tail=(2,))
        return np.stack([self.fx * xy[..., 0] + self.cx, self.fy * xy[..., 1] + self.cy], -1)

    def with_intrinsics_error(self, frac: np.ndarray) -> PinholeCamera:
        """Copy with fx, fy, cx, cy multiplied by (1 + frac[i]); frac (4,) fractional errors.

        Used for calibration-error studies; the image size is unchanged.
        """
        f = as_array(frac, "frac")
        if f.shape != (4,):
            raise VisionError(f"frac: expected shape (4,) for (fx, fy, cx, cy), got {f.shape}")
        if np.any(f[:2] <= -1.0):
            raise VisionError(f"frac: errors on fx, fy must be > -1 (positive focal), got {f[:2]}")
        return replace(
            self,
            fx=self.fx * (1.0 + f[0]),
            fy=self.fy * (1.0 + f[1]),
            cx=self.cx * (1.0 + f[2]),
            cy=self.cy * (1.0 + f[3]),
        )

    def scaled(
        self, err_fx: float = 0.0, err_fy: float = 0.0, err_cx: float = 0.0, err_cy: float = 0.0
    ) -> PinholeCamera:
        """Same as :meth:`with_intrinsics_error` with the four fractions as arguments."""
        return self.with_intrinsics_error(np.array([err_fx, err_fy, err_cx, err_cy], float))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a
