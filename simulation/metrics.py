"""Run metrics as pure functions of logged arrays (shared by the Drake and kinematic loops)."""

from __future__ import annotations

import numpy as np

from controllers.base import DIAG_INDEX, Fault


def feature_error_px(uv: np.ndarray, uv_desired: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """RMS pixel error over visible marks per frame.

    uv: (T, 2N) px, uv_desired: (N, 2) px, visible: (T, N). Frames with no visible mark give
    +inf (never NaN).
    """
    T = uv.shape[0]
    if T == 0:
        return np.zeros(0)
    d2 = np.sum((uv.reshape(T, -1, 2) - uv_desired[None]) ** 2, axis=2)
    vis = visible > 0.5
    count = vis.sum(axis=1)
    total = np.where(vis, d2, 0.0).sum(axis=1)
    out = np.full(T, np.inf)
    ok = count > 0
    out[ok] = np.sqrt(total[ok] / count[ok])
    return out


def time_to_converge(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First time after which err stays below threshold to the end; None if it never does."""
    above = np.flatnonzero(~(err < threshold))
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    if last == len(err) - 1:
        return None
    return float(t[last + 1])


def first_below(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First time err < threshold (s); None if never."""
    hit = np.flatnonzero(err < threshold)
    return float(t[hit[0]]) if len(hit) else None


def tracking_lag_px(t: np.ndarray, err: np.ndarray, window: float) -> float | None:
    """Max error over the last `window` fraction (0, 1] of the run (px); None if empty."""
    if len(err) == 0:
        return None
    start = t[0] + (1.0 - window) * (t[-1] - t[0])
    return float(np.max(err[t >= start - 1e-12]))


def first_fault_times(t: np.ndarray, diagnostics: np.ndarray) -> dict[str, dict]:
    """For each Fault flag seen in the diagnostics log (T, D): first time (s) and frames."""
    flags = diagnostics[:, DIAG_INDEX["faults"]].astype(np.int64)
    out = {}
    for f in Fault:
        if f == Fault.NONE:
            continue
        hit = (flags & int(f)) != 0
        if np.any(hit):
            out[f.name.lower()] = {"first_time_s": float(t[np.argmax(hit)]),
                                   "frames": int(hit.sum())}
    return out


def camera_positions(kinematics, q: np.ndarray, stride: int = 1) -> np.ndarray:
    """Camera positions p_WC (K, 3) m at every `stride`-th posture of q (T, 6) rad."""
    q = np.asarray(q)[::stride, :6]
    return np.array([kinematics.X_WC(qi)[:3, 3] for qi in q]).reshape(-1, 3)


def path_length(p: np.ndarray) -> float:
    """Length (m) of a polyline (T, 3)."""
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def growing_run(err: np.ndarray) -> int:
    """How many of the last frames in a row the error grew."""
    n = 0
    for i in range(len(err) - 1, 0, -1):
        if err[i] > err[i - 1]:
            n += 1
        else:
            break
    return n


def event_times(t: np.ndarray, events: dict[str, np.ndarray]) -> dict[str, dict]:
    """For each named boolean mask (T,) over sample times t (T,) that is ever true: the first
    time (s), the number of samples and the fraction of samples it holds."""
    out = {}
    for name, mask in events.items():
        mask = np.asarray(mask, dtype=bool)
        if len(mask) and np.any(mask):
            out[name] = {"first_time_s": float(t[np.argmax(mask)]), "frames": int(mask.sum()),
                         "fraction": float(np.mean(mask))}
    return out


def depth_relative_error(depth: np.ndarray, depth_true: np.ndarray,
                         visible: np.ndarray) -> dict[str, float | None]:
    """|Z - Z_true| / Z_true over the visible marks of every frame (depth, depth_true (K, N) m,
    visible (K, N)): median, 95th percentile and max (None without a visible mark)."""
    m = (np.asarray(visible) > 0.5) & (np.asarray(depth_true) > 0.0)
    if not m.any():
        return {"median": None, "p95": None, "max": None}
    r = np.abs(depth[m] - depth_true[m]) / depth_true[m]
    return {"median": float(np.median(r)), "p95": float(np.percentile(r, 95)),
            "max": float(np.max(r))}


def received_depth_error(logs: dict[str, np.ndarray], sensing_depth: str
                         ) -> dict[str, float | None] | None:
    """`depth_relative_error` of the depths the law received (the log `depth`, (K, N) m)
    against the truth: `depth_true` where a depth source changed them (sensing.depth other
    than true, or a depth fault); else, with the rendered camera's measured depths
    (sensing.depth: measured, no fault), against its analytic projection
    `depth_projected`. None when the law received the truth itself (sensing.depth: true
    without a fault: the simulator's exact depths, whichever camera)."""
    if "depth_true" in logs:
        return depth_relative_error(logs["depth"], logs["depth_true"], logs["visible"])
    if sensing_depth == "true" or "depth_projected" not in logs:
        return None
    return depth_relative_error(logs["depth"], logs["depth_projected"], logs["visible"])


def detected_depth_error(logs: dict[str, np.ndarray]) -> dict[str, float | None] | None:
    """`depth_relative_error` of the rendered camera's own depths of the marks
    (`depth_detected`: from the depth image, or from the marks' size without one) against
    the analytic projection (`depth_projected`), whether or not the law received them; None
    without the rendered camera's logs."""
    if "depth_detected" not in logs or "depth_projected" not in logs:
        return None
    return depth_relative_error(logs["depth_detected"], logs["depth_projected"],
                                logs["visible"])
