"""`MarkDetector`: the feature-extraction block between a rendered camera and the controller.

Inputs   color_image (ImageRgba8U, abstract), depth_image (ImageDepth32F m, abstract; only
         with depth_image=True)
Outputs  uv (2N px, rows u1 v1 u2 v2 ...), depth (N m), visible (N, 1 = detected)

With depth_image=False the detector reads the colour image only (the sensor then renders no
depth image): the depths are the marks' distances from their known radius and image size,
and the occluder test is by colour (`vision.mark_detection.detect_marks` with depth None).

The outputs are exactly `CameraFeatureProjector`'s, so the estimator and every controller
run unchanged. A frame is taken every 1/rate_hz s (offset 0, as the projector's) and held;
its periodic update evaluates the sensor's images, so the scene is rendered once per frame.
Per frame: the image faults (`vision.mark_detection.apply_image_faults`: Gaussian blur,
Gaussian noise seeded by (seed, frame)), then `detect_marks`, then the frame faults on the
measurements through the projector's own pipeline (vision.frame_pipeline.advance_frames:
pixel noise, latency, dropout).

Regions of interest (roi=True): each mark is searched for in a window around its predicted
centre (`vision.mark_detection.predict_regions`: the last measurement moved by its last
motion), with a full-frame search on the first frame, for a mark lost in the last frame and
when a window fails. The last two measurements the prediction needs are Context state (the
`track` discrete state group: uv_last (2N), visible_last (N), Z_last (N), uv_prev (2N),
visible_prev (N)), updated with the frame; a dropped frame leaves them as they were.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from common import seeds
from diagrams.ports import declare_state_slices
from vision.camera import PinholeCamera
from vision.frame_pipeline import FrameFaults, advance_frames, apply_pixel_noise, initial_frames
from vision.mark_detection import (
    DetectorParams,
    apply_image_faults,
    detect_marks,
    predict_regions,
)


def image_noise_rng(seed: int, frame_index: int) -> np.random.Generator:
    """The generator of the image noise of one frame (the figures replay it)."""
    return np.random.default_rng(seeds.image_noise(seed, frame_index))


def detect_frame(
    rgba: np.ndarray,
    depth: np.ndarray,
    camera: PinholeCamera,
    n_marks: int,
    params: DetectorParams,
    image_noise_std: float = 0.0,
    image_blur_px: float = 0.0,
    pixel_noise_px: float = 0.0,
    seed: int = 0,
    frame_index: int = 0,
    regions: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One frame: image faults, detection (in `regions`, see detect_marks), pixel noise.
    Returns (image (H, W, 3) uint8 after faults, uv (N, 2) px, Z (N,) m, visible (N,) bool).
    """
    if image_noise_std == 0.0 and image_blur_px == 0.0:  # no copy: detection reads RGB
        img, det = rgba[..., :3], detect_marks(rgba, depth, camera, params, n_marks, regions)
    else:
        rng = image_noise_rng(seed, frame_index) if image_noise_std > 0 else None
        img = apply_image_faults(rgba, image_noise_std, image_blur_px, rng)
        det = detect_marks(img, depth, camera, params, n_marks, regions)
    uv, visible = apply_pixel_noise(det.uv, det.visible, camera, pixel_noise_px, seed,
                                    frame_index)  # the frame pipeline's noise
    return img, uv, det.depth, visible


class MarkDetector(LeafSystem):
    """Detected marks from an RgbdSensor's colour and depth images (see the module doc)."""

    def __init__(
        self,
        camera: PinholeCamera,
        n_marks: int,
        rate_hz: float,
        params: DetectorParams | None = None,
        image_noise_std: float = 0.0,
        image_blur_px: float = 0.0,
        noise_px: float = 0.0,
        latency_frames: int = 0,
        dropout: float = 0.0,
        seed: int = 0,
        roi: bool = True,
        depth_image: bool = True,
    ) -> None:
        super().__init__()
        self.set_name("mark_detector")
        self.camera = camera
        self.N = int(n_marks)
        self.params = params or DetectorParams()
        self.period_s = 1.0 / rate_hz
        self.image_noise_std = float(image_noise_std)
        self.image_blur_px = float(image_blur_px)
        self.faults = FrameFaults(float(noise_px), int(latency_frames), float(dropout), int(seed))
        self.noise_px, self.dropout = self.faults.noise_px, self.faults.dropout
        self.latency = self.faults.latency_frames
        self.seed = self.faults.seed
        self.roi = bool(roi)

        self.color_image_port = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U()))
        self.depth_image_port = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F())) if depth_image else None
        n = self.N
        self._frame_size = 4 * n  # uv (2N), Z (N), visible (N)
        self._state = self.DeclareDiscreteState(
            BasicVector(np.zeros(self._frame_size * (self.latency + 1))))
        self._track = self.DeclareDiscreteState(7 * n)  # see the module docstring
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, 0.0, self._sample)
        ports = declare_state_slices(
            self, self._state, {"uv": 2 * n, "depth": n, "visible": n},
            start=self.latency * self._frame_size,
        )
        self.uv_port, self.depth_port, self.visible_port = ports.values()

    def track(self, context: Context) -> dict[str, np.ndarray]:
        """The `track` state by name: uv_last (N, 2) px, visible_last (N,), Z_last (N,) m,
        uv_prev (N, 2) px, visible_prev (N,) (the last two measured frames)."""
        x = context.get_discrete_state(self._track).get_value()
        n = self.N
        return {"uv_last": x[:2 * n].reshape(n, 2), "visible_last": x[2 * n:3 * n],
                "Z_last": x[3 * n:4 * n], "uv_prev": x[4 * n:6 * n].reshape(n, 2),
                "visible_prev": x[6 * n:]}

    def regions(self, track: np.ndarray) -> np.ndarray | None:
        """The search windows (N, 4) px for the next frame from the `track` state (None: the
        whole frame, with roi=False)."""
        if not self.roi:
            return None
        n = self.N
        uv_last, vis_last, Z_last = track[:2 * n], track[2 * n:3 * n], track[3 * n:4 * n]
        uv_prev, vis_prev = track[4 * n:6 * n], track[6 * n:]
        return predict_regions(uv_last, vis_last > 0.5, Z_last, uv_prev, vis_prev > 0.5,
                               self.camera, self.params.mark_radius_m)

    def capture(self, context: Context, frame_index: int,
                regions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One frame's detections (uv (N, 2) px, Z (N,) m, visible (N,)) from the current
        images, image faults applied, before the frame faults (vision.frame_pipeline)."""
        rgba = self.color_image_port.Eval(context).data
        depth = (None if self.depth_image_port is None
                 else self.depth_image_port.Eval(context).data[..., 0])
        _, uv, Z, visible = detect_frame(
            rgba, depth, self.camera, self.N, self.params, self.image_noise_std,
            self.image_blur_px, 0.0, self.seed, frame_index, regions)
        return uv, Z, visible

    def _new_track(self, frame: np.ndarray, track: np.ndarray) -> np.ndarray:
        """[this frame's uv, visible, Z; the last frame's uv, visible] (7N)."""
        n = self.N
        uv, Z, vis = frame[:2 * n], frame[2 * n:3 * n], frame[3 * n:]
        return np.concatenate([uv, vis, Z, track[:2 * n], track[2 * n:3 * n]])

    def _frame_index(self, context: Context) -> int:
        return int(round(context.get_time() / self.period_s))

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> None:
        buffer, frame = initial_frames(  # the first frame: a full-frame search
            lambda: self.capture(context, 0), self.camera, self.faults)
        discrete_state.get_mutable_vector(self._state).SetFromVector(buffer)
        discrete_state.get_mutable_vector(self._track).SetFromVector(
            self._new_track(frame, np.zeros(7 * self.N)))

    def _sample(self, context: Context, discrete_state: DiscreteValues) -> None:
        k = self._frame_index(context)
        buffer = context.get_discrete_state(self._state).get_value()
        track = context.get_discrete_state(self._track).get_value()
        taken = []  # the frame pipeline captures only a frame that is not dropped

        def capture():
            taken.append(k)
            return self.capture(context, k, self.regions(track))

        buffer, _ = advance_frames(buffer, k, capture, self.camera, self.faults)
        discrete_state.get_mutable_vector(self._state).SetFromVector(buffer)
        if taken:  # the newest frame in the buffer is the one just measured
            discrete_state.get_mutable_vector(self._track).SetFromVector(
                self._new_track(buffer[: self._frame_size], track))
