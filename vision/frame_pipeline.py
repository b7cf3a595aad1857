"""The camera's frame faults, one pure pipeline: pixel noise, dropout, latency.

Both cameras of the Drake loop (diagrams.feature_projector, the analytic projection, and
diagrams.mark_detector, the rendered image's detections) and the kinematic fast path
(simulation.task) deliver frames through :func:`advance_frames`, so each fault acts once
and identically wherever the frame comes from.

A frame is a flat vector [uv (2N px, u1 v1 u2 v2 ...), Z (N m), visible (N, 0/1)]. The buffer
holds the last ``latency + 1`` frames taken, newest first; the delivered frame is the oldest,
``latency`` frames old. Per camera frame k:

  dropout   with probability ``dropout`` (rng [seed, k, 1]) frame k is not delivered: its slot
            repeats the newest frame in the buffer (the last one taken), nothing is captured;
  noise     Gaussian pixel noise of std ``noise_px`` (rng [seed, k], shape (N, 2)) on the
            visible marks' pixels; a mark that the noise pushes out of the image is hidden;
  latency   the frame taken at k is delivered at k + latency.

Frame 0 fills the whole buffer (the camera has seen the start for as long as it matters).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from common import seeds
from vision.camera import PinholeCamera

__all__ = [
    "FrameFaults",
    "advance_frames",
    "apply_pixel_noise",
    "frame_dropped",
    "initial_frames",
    "pixel_noise",
    "split_frame",
]

@dataclass(frozen=True)
class FrameFaults:
    """The frame faults: pixel noise std (px), latency (whole frames), dropout probability,
    and the seed of their random streams."""

    noise_px: float = 0.0
    latency_frames: int = 0
    dropout: float = 0.0
    seed: int = 0

    @property
    def slots(self) -> int:
        """Frames the buffer holds (latency + 1)."""
        return int(self.latency_frames) + 1


def pixel_noise(num_points: int, noise_px: float, seed: int, frame_index: int) -> np.ndarray:
    """The pixel noise (N, 2) px of frame `frame_index`: N(0, noise_px^2), rng [seed, frame]."""
    rng = np.random.default_rng(seeds.pixel_noise(seed, frame_index))
    return rng.normal(0.0, noise_px, size=(num_points, 2))


def frame_dropped(dropout: float, seed: int, frame_index: int) -> bool:
    """Whether frame `frame_index` is dropped (never delivered), rng [seed, frame, 1]."""
    if dropout <= 0.0:
        return False
    rng = np.random.default_rng(seeds.dropout(seed, frame_index))
    return bool(rng.random() < dropout)


def apply_pixel_noise(
    uv: np.ndarray, visible: np.ndarray, camera: PinholeCamera, noise_px: float, seed: int,
    frame_index: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(uv (N, 2) px, visible (N,) bool) with frame `frame_index`'s noise on the visible marks
    (hidden rows unchanged); a mark pushed out of [0, width) x [0, height) becomes hidden."""
    if noise_px <= 0.0:
        return uv, visible
    noisy = uv + pixel_noise(uv.shape[0], noise_px, seed, frame_index)
    u, v = noisy[:, 0], noisy[:, 1]
    vis = visible & (u >= 0.0) & (u < camera.width) & (v >= 0.0) & (v < camera.height)
    return np.where(vis[:, None], noisy, uv), vis


def split_frame(frame: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat frame -> (uv (N, 2) px, Z (N,) m, visible (N,) bool)."""
    return frame[: 2 * n].reshape(n, 2), frame[2 * n : 3 * n], frame[3 * n :] > 0.5


def _flat(uv: np.ndarray, Z: np.ndarray, visible: np.ndarray) -> np.ndarray:
    return np.concatenate([uv.reshape(-1), Z, visible.astype(float)])


Capture = Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _take(capture: Capture, camera: PinholeCamera, faults: FrameFaults, k: int) -> np.ndarray:
    uv, Z, vis = capture()
    uv, vis = apply_pixel_noise(uv, np.asarray(vis, bool), camera, faults.noise_px,
                                faults.seed, k)
    return _flat(uv, Z, vis)


def initial_frames(
    capture: Capture, camera: PinholeCamera, faults: FrameFaults
) -> tuple[np.ndarray, np.ndarray]:
    """(buffer (slots * 4N), delivered frame (4N)) at start: frame 0 (with its noise) in every
    slot. `capture()` returns the raw (uv (N, 2) px, Z (N,) m, visible (N,) bool)."""
    frame = _take(capture, camera, faults, 0)
    return np.tile(frame, faults.slots), frame


def advance_frames(
    buffer: np.ndarray, frame_index: int, capture: Capture, camera: PinholeCamera,
    faults: FrameFaults,
) -> tuple[np.ndarray, np.ndarray]:
    """One camera frame: (new buffer, delivered frame (4N)); see the module docstring.

    `capture()` is called only when the frame is not dropped; `camera` is the true camera
    (its image bounds decide which noisy marks stay in view).
    """
    size = buffer.shape[0] // faults.slots
    if frame_dropped(faults.dropout, faults.seed, frame_index):
        frame = buffer[:size].copy()
    else:
        frame = _take(capture, camera, faults, frame_index)
    if faults.latency_frames == 0:
        return frame, frame
    shifted = np.concatenate([frame, buffer[:-size]])
    return shifted, shifted[-size:]
