"""diagrams/: the real gaps among the survivors of the fresh seed-5 mutation sample
(docs/mutation.md, "vision/, laws and diagrams/: fresh seed 5"): the MarkDetector's search
windows from its track state, by hand, and the read-only defaults a law is given for the
controller's unconnected optional inputs."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base import Command, Observation, empty_diagnostics
from diagrams.mark_detector import MarkDetector
from diagrams.servo_controller import VisualServoController
from vision.camera import PinholeCamera

CAM = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)


def test_search_windows_from_the_track_by_hand():
    """Default radius r = 2.5 mm, margin 4 px; half = 1.5 fx r / Z + 2 + |motion|_inf + 4.
    mark 0: seen in both frames, (190, 152) -> (200, 150), Z 0.5 m: motion (10, -2), centre
      (210, 148), half = 6 + 2 + 10 + 4 = 22: [188, 126, 233, 171) (hi = ceil + 1);
    mark 1: seen last only (its previous uv is stale), Z 0.8 m: no motion, centre (400, 300),
      half = 3.75 + 2 + 4 = 9.75: [390, 290, 411, 311);
    mark 2: not seen last: no window (zeros, a full-frame search)."""
    det = MarkDetector(CAM, 3, 50.0)
    uv_last = [200.0, 150.0, 400.0, 300.0, 50.0, 60.0]
    vis_last = [1.0, 1.0, 0.0]
    Z_last = [0.5, 0.8, 0.6]
    uv_prev = [190.0, 152.0, 380.0, 300.0, 40.0, 60.0]
    vis_prev = [1.0, 0.0, 1.0]
    track = np.array(uv_last + vis_last + Z_last + uv_prev + vis_prev)
    np.testing.assert_array_equal(det.regions(track),
                                  [[188, 126, 233, 171], [390, 290, 411, 311], [0, 0, 0, 0]])
    assert MarkDetector(CAM, 3, 50.0, roi=False).regions(track) is None


class _Writer:
    """A law that writes into the F and pose error it is given (a misbehaving law)."""

    name, period_s, needs_fundamental, needs_pose_error = "writer", 0.02, False, False

    def memory_size(self) -> int:
        return 0

    def initial_memory(self) -> np.ndarray:
        return np.zeros(0)

    def command(self, obs: Observation, memory: np.ndarray) -> Command:
        obs.F[0, 0] = 1.0
        return Command(qdot=np.zeros(6), memory=memory, diagnostics=empty_diagnostics())


def test_the_defaults_of_unconnected_inputs_are_read_only(case_task):
    """An unconnected fundamental / camera_pose_error reaches the law as read-only zeros, so
    a law that writes into them fails at once instead of changing what every later frame
    sees."""
    ctl = VisualServoController(_Writer(), 8)
    ctx = ctl.CreateDefaultContext()
    uv_d = case_task.uv_desired.reshape(-1)
    for name, v in {"uv": uv_d + 3.0, "uv_desired": uv_d, "depth": case_task.Z_desired,
                    "visible": np.ones(8),
                    "robot_state": np.r_[case_task.q0, np.zeros(6)]}.items():
        ctl.GetInputPort(name).FixValue(ctx, v)
    obs = ctl.observation(ctx)
    for a in (obs.F, obs.camera_pose_error):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        ctl.law.command(obs, np.zeros(0))
    again = ctl.observation(ctx)
    np.testing.assert_array_equal(again.F, np.zeros((3, 3)))
    np.testing.assert_array_equal(again.camera_pose_error, np.zeros(6))
