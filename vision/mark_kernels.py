"""The mark detector's compiled per-frame kernels (`common.jit.njit`), called by
`vision.mark_detection` with inputs already checked.

One call detects every mark of a frame (`detect_kernel`): each mark's window (or the whole
frame) classified by hue, its pixels labelled in 8-connected pieces, the largest piece's
level-set moments, each level's cone axis (a 3x3 symmetric eigenproblem, Jacobi), the
silhouette, border and fill tests and the occluder test, all in loops over the pixels of one
mark at a time. The arithmetic is the numpy detector's, expression for expression (the sums
of integer pixel offsets are exact), so the answers are the same up to the eigen-solver's
rounding (~1e-12 px). Pixel conventions as `vision.camera`: pixel (row i, column j) covers
[j, j+1) x [i, i+1), its centre at (j + 0.5, i + 0.5) px.

Reason codes are `vision.mark_detection.Reason`'s values (VISIBLE 0 ... NO_DEPTH 5). The
detector's parameters come as one float array `prm` (P_* below) and the camera as
`cam` = [fx, fy, cx, cy, W, H].
"""

from __future__ import annotations

import math

import numpy as np

from common.jit import njit

VISIBLE, MISSING, TOO_SMALL, BORDER, OCCLUDED, NO_DEPTH = 0, 1, 2, 3, 4, 5
# Indices into prm (the float array of the detector's parameters).
(P_RADIUS, P_MIN_AREA, P_BORDER, P_MIN_FILL, P_OCC_TOL, P_MIN_V8, P_MIN_SAT, P_HUE_TOL,
 P_MIN_VALUE) = range(9)
N_PRM = 9
# The colour occluder test looks this far inside the first contour (px): at 0.1 px it flags
# 2-5 % of the visible marks of unfaulted renders, at 0.2 none (measured, both engines).
INNER_MARGIN_PX = 0.2
NEIGHBOURS = np.array([[-1, -1], [-1, 0], [-1, 1], [0, -1], [0, 1], [1, -1], [1, 0], [1, 1]])


# ----------------------------------------------------------------------------- pixels
@njit
def pixel_mark(r8: int, g8: int, b8: int, min_v8: int, min_sat: float, hue_tol: float,
               n_marks: int) -> int:
    """The mark (0..n_marks-1) whose hue bin holds the pixel (r8, g8, b8) 0-255, or -1: its
    value >= min_v8, saturation >= min_sat, hue within hue_tol deg of k x 45 deg."""
    mx = max(r8, g8, b8)
    mn = min(r8, g8, b8)
    if mx < min_v8 or mx - mn < (mx >> 2):  # integer pre-screen
        return -1
    vmax = float(mx)
    chroma = vmax - mn
    if not chroma >= min_sat * vmax:
        return -1
    r, g, b = float(r8), float(g8), float(b8)
    if vmax == r:
        hue = ((g - b) / chroma) % 6.0 * 60.0
    elif vmax == g:
        hue = ((b - r) / chroma + 2.0) * 60.0
    else:
        hue = ((r - g) / chroma + 4.0) * 60.0
    k = int(np.rint(hue / 45.0)) % 8
    off = abs((hue - k * 45.0 + 180.0) % 360.0 - 180.0)
    if off <= hue_tol and k < n_marks:
        return k
    return -1


@njit
def classify_window(rgb, r0: int, c0: int, r1: int, c1: int, only: int, prm, n_marks: int):
    """Classified pixels of rgb[r0:r1, c0:c1] (H, W, 3|4) uint8, raster order: rows, cols,
    mark, value (P,) each (value: max channel, 0-255, float). only >= 0: that mark's only."""
    n = max(r1 - r0, 0) * max(c1 - c0, 0)
    rows = np.empty(n, np.int64)
    cols = np.empty(n, np.int64)
    ks = np.empty(n, np.int64)
    vals = np.empty(n, np.float64)
    min_v8, min_sat, hue_tol = int(prm[P_MIN_V8]), prm[P_MIN_SAT], prm[P_HUE_TOL]
    m = 0
    for i in range(r0, r1):
        for j in range(c0, c1):
            r8, g8, b8 = int(rgb[i, j, 0]), int(rgb[i, j, 1]), int(rgb[i, j, 2])
            k = pixel_mark(r8, g8, b8, min_v8, min_sat, hue_tol, n_marks)
            if k < 0 or (only >= 0 and k != only):
                continue
            rows[m], cols[m], ks[m], vals[m] = i, j, k, float(max(r8, g8, b8))
            m += 1
    return rows[:m], cols[:m], ks[:m], vals[:m]


@njit
def label_pieces(rows, cols):
    """8-connected pieces of the pixels (rows, cols) (P,): labels (P,) 1..n numbered in raster
    order of each piece's first pixel (scipy.ndimage.label's numbering) and sizes (n,)."""
    P = len(rows)
    labels = np.zeros(P, np.int64)
    if P == 0:
        return labels, np.zeros(0, np.int64)
    r0, c0, r1, c1 = rows.min(), cols.min(), rows.max(), cols.max()
    h, w = r1 - r0 + 1, c1 - c0 + 1
    grid = np.full((h, w), -1, np.int64)  # the pixel's index, -1: not a pixel
    for p in range(P):
        grid[rows[p] - r0, cols[p] - c0] = p
    sizes = np.zeros(P, np.int64)
    stack = np.empty(P, np.int64)
    n = 0
    for i in range(h):
        for j in range(w):
            p = grid[i, j]
            if p < 0 or labels[p] != 0:
                continue
            n += 1
            labels[p] = n
            top = 0
            stack[0] = p
            count = 0
            while top >= 0:
                q = stack[top]
                top -= 1
                count += 1
                qi, qj = rows[q] - r0, cols[q] - c0
                for d in range(8):
                    a, b = qi + NEIGHBOURS[d, 0], qj + NEIGHBOURS[d, 1]
                    if 0 <= a < h and 0 <= b < w:
                        s = grid[a, b]
                        if s >= 0 and labels[s] == 0:
                            labels[s] = n
                            top += 1
                            stack[top] = s
            sizes[n - 1] = count
    return labels, sizes[:n]


@njit
def main_piece(rows, cols, min_area: int):
    """(reason, area, in_main (P,) bool) of one mark's classified pixels: the largest piece
    (the first in label order on a tie) is the mark, of `area` px; VISIBLE when it may be
    measured, TOO_SMALL below min_area, OCCLUDED with a second piece of real size (>=
    max(min_area // 4, 0.05 area): the blob is cut). in_main is all False unless VISIBLE."""
    labels, sizes = label_pieces(rows, cols)
    in_main = np.zeros(len(rows), np.bool_)
    main, area, second = 0, -1, -1
    for s in range(len(sizes)):
        if sizes[s] > area:
            main, second, area = s, area, sizes[s]
        elif sizes[s] > second:
            second = sizes[s]
    if area < min_area:
        return TOO_SMALL, area, in_main
    if len(sizes) > 1 and second >= max(min_area // 4, 0.05 * area):
        return OCCLUDED, area, in_main
    for p in range(len(rows)):
        in_main[p] = labels[p] == main + 1
    return VISIBLE, area, in_main


# ----------------------------------------------------------------------------- moments
@njit
def brightest_first(vals):
    """The order (P,) int64 of vals (P,) by decreasing value, ties in their given order (a
    stable bottom-up merge sort)."""
    P = len(vals)
    order = np.arange(P)
    tmp = np.empty(P, np.int64)
    width = 1
    while width < P:
        for lo in range(0, P, 2 * width):
            mid, hi = min(lo + width, P), min(lo + 2 * width, P)
            a, b, k = lo, mid, lo
            while a < mid and b < hi:
                if vals[order[b]] > vals[order[a]]:  # strictly brighter: stable
                    tmp[k] = order[b]
                    b += 1
                else:
                    tmp[k] = order[a]
                    a += 1
                k += 1
            while a < mid:
                tmp[k] = order[a]
                a += 1
                k += 1
            while b < hi:
                tmp[k] = order[b]
                b += 1
                k += 1
        order, tmp = tmp, order
        width *= 2
    return order


@njit
def level_moments(rows, cols, vals, levels, min_area: int):
    """Rows [n, cu, cv, cuu, cuv, cvv] (L, 6) of one blob's level sets (the pixels at least
    levels[l] x its peak bright): area (px), area centroid (px), covariance (px^2, each pixel
    square's 1/12 included); valid (L,) bool, the levels kept: the first when the blob has a
    pixel, then each while it has min_area pixels. The level sets are prefixes of the pixels
    sorted by brightness (stable), so their moments come from one running sum of integer
    offsets from the brightest pixel (exact)."""
    P, L = len(vals), len(levels)
    m = np.zeros((L, 6))
    valid = np.zeros(L, np.bool_)
    if P == 0 or L == 0:
        return m, valid
    order = brightest_first(vals)
    peak = vals[order[0]]
    u_ref, v_ref = cols[order[0]] + 0.5, rows[order[0]] + 0.5
    cum = np.empty((P, 5))
    s0 = s1 = s2 = s3 = s4 = 0.0
    for q in range(P):
        du = (cols[order[q]] + 0.5) - u_ref
        dv = (rows[order[q]] + 0.5) - v_ref
        s0 += du
        s1 += dv
        s2 += du * du
        s3 += du * dv
        s4 += dv * dv
        cum[q, 0], cum[q, 1], cum[q, 2], cum[q, 3], cum[q, 4] = s0, s1, s2, s3, s4
    ok = True
    for lev in range(L):
        bound = levels[lev] * peak
        count = 0
        for q in range(P):
            if vals[q] >= bound:
                count += 1
        if lev == 0:
            ok = count > 0
        else:
            ok = ok and count >= min_area
        valid[lev] = ok
        e = max(count, 1) - 1
        k = float(count) if ok else 1.0
        mu, mv = cum[e, 0] / k, cum[e, 1] / k
        m[lev, 0], m[lev, 1], m[lev, 2] = k, mu + u_ref, mv + v_ref
        m[lev, 3] = cum[e, 2] / k - mu * mu + 1.0 / 12.0
        m[lev, 4] = cum[e, 3] / k - mu * mv
        m[lev, 5] = cum[e, 4] / k - mv * mv + 1.0 / 12.0
    return m, valid


@njit
def eigh3(A):
    """Eigenvalues (3,) ascending and unit eigenvectors (3, 3) (columns) of the symmetric
    3x3 matrix A (cyclic Jacobi rotations, to full precision)."""
    a = A.copy()
    V = np.eye(3)
    for _ in range(60):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        diag = a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]
        if off <= 1e-36 * diag or off == 0.0:
            break
        for pq in range(3):  # the pairs (0, 1), (0, 2), (1, 2)
            p, q = (0, 0, 1)[pq], (1, 2, 2)[pq]
            apq = a[p, q]
            if apq == 0.0:
                continue
            theta = (a[q, q] - a[p, p]) / (2.0 * apq)
            if abs(theta) > 1e150:
                t = 0.5 / theta
            else:
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):  # a <- a J (columns p, q)
                akp, akq = a[k, p], a[k, q]
                a[k, p], a[k, q] = c * akp - s * akq, s * akp + c * akq
            for k in range(3):  # a <- J^T a (rows p, q)
                apk, aqk = a[p, k], a[q, k]
                a[p, k], a[q, k] = c * apk - s * aqk, s * apk + c * aqk
            for k in range(3):
                vkp, vkq = V[k, p], V[k, q]
                V[k, p], V[k, q] = c * vkp - s * vkq, s * vkp + c * vkq
    w = np.array([a[0, 0], a[1, 1], a[2, 2]])
    idx = np.arange(3)
    for i in range(1, 3):  # ascending (insertion sort of three)
        j = i
        while j > 0 and w[idx[j]] < w[idx[j - 1]]:
            idx[j], idx[j - 1] = idx[j - 1], idx[j]
            j -= 1
    return w[idx], V[:, idx]


@njit
def cone_axis(m_row, fx: float, fy: float, cx: float, cy: float):
    """The projection (u, v) px of the axis of the circular cone whose image is the moment
    ellipse m_row (6,) (`level_moments`), ok (False: not a real cone's image, or its axis is
    parallel to the image plane; u, v then meaningless) and tan^2 of its half-angle beta.

    In normalized coordinates the moment ellipse's conic is the cone itself, Q = [[A, b],
    [b^T, c]] with A = inv(4 cov); the axis is the eigenvector of the eigenvalue of odd
    sign, and tan^2 beta = -w_odd / w_pair (the pair's mean)."""
    x, y = (m_row[1] - cx) / fx, (m_row[2] - cy) / fy
    sxx, sxy, syy = m_row[3] / (fx * fx), m_row[4] / (fx * fy), m_row[5] / (fy * fy)
    det = 4.0 * (sxx * syy - sxy * sxy)
    a11, a12, a22 = syy / det, -sxy / det, sxx / det
    b1, b2 = -(a11 * x + a12 * y), -(a12 * x + a22 * y)
    c = -(x * b1 + y * b2) - 1.0
    Q = np.array([[a11, a12, b1], [a12, a22, b2], [b1, b2, c]])
    for e in Q.ravel():
        if not np.isfinite(e):
            return 0.0, 0.0, False, 0.0
    w, V = eigh3(Q)
    s0, s1, s2 = np.sign(w[0]), np.sign(w[1]), np.sign(w[2])
    if s0 == s1 and s1 == s2:
        return 0.0, 0.0, False, 0.0
    odd = 0 if (s0 != s1 and s1 == s2) else 2
    az = V[2, odd]
    if not abs(az) >= 1e-12:
        return 0.0, 0.0, False, 0.0
    pair = 0.5 * (w[0] + w[1] + w[2] - w[odd])
    return fx * V[0, odd] / az + cx, fy * V[1, odd] / az + cy, True, -w[odd] / pair


@njit
def level_centre(rows, cols, vals, levels, min_area: int, cam, cone_correction: bool,
                 need_angle: bool):
    """One blob's projected sphere centre (u, v) px: its levels' cone axes (plain area
    centroids without cone_correction) averaged by area; status 0 ok, 1 no level, 2 a level's
    conic (with the cone correction; the first level's with need_angle) is not a real cone's
    image; tan^2 of the first level's cone's half-angle (0 unless need_angle and ok)."""
    fx, fy, cx, cy = cam[0], cam[1], cam[2], cam[3]
    m, valid = level_moments(rows, cols, vals, levels, min_area)
    if len(levels) == 0 or not valid[0]:
        return 0.0, 0.0, 1, 0.0
    su, sv, total = 0.0, 0.0, 0.0
    status, tan2 = 0, 0.0
    for lev in range(len(levels)):
        if not valid[lev]:
            break
        w = m[lev, 0]
        cu, cvv = m[lev, 1], m[lev, 2]
        if cone_correction or need_angle:
            au, av, ok, t2 = cone_axis(m[lev], fx, fy, cx, cy)
            if cone_correction:
                cu, cvv = au, av
                if not ok:
                    status = 2
            if need_angle and lev == 0:
                if ok:
                    tan2 = t2
                else:
                    status = 2
        su += w * cu
        sv += w * cvv
        total += w
    if status != 0:
        return 0.0, 0.0, status, 0.0
    total = total if total > 0 else 1.0
    return su / total, sv / total, 0, tan2


@njit
def angular_radius_k(tan2_level0, peak, level0: float, min_value: float):
    """(r / |c|, k) of a ball from its first level set's cone (tan^2 of its half-angle) and
    its peak brightness (0-255): see `vision.mark_detection.angular_radius`."""
    bound = np.maximum(np.ceil(level0 * peak), math.ceil(min_value * 255.0))
    f = np.minimum((bound - 0.5) / peak, 0.999)
    sin_beta = np.sqrt(tan2_level0 / (1.0 + tan2_level0))
    k = np.sqrt(1.0 - f * f)
    return sin_beta / k, k


# ----------------------------------------------------------------------------- silhouette
@njit
def bilinear(img, u: float, v: float) -> float:
    """img (H, W) at continuous pixel coordinates (u, v) (pixel centres at +0.5),
    extrapolated from the nearest 2x2 cell beyond the outer centres."""
    H, W = img.shape
    x, y = u - 0.5, v - 0.5
    j0 = int(min(max(math.floor(x), 0.0), W - 2.0))
    i0 = int(min(max(math.floor(y), 0.0), H - 2.0))
    fx, fy = x - j0, y - i0
    q00, q01 = float(img[i0, j0]), float(img[i0, j0 + 1])
    q10, q11 = float(img[i0 + 1, j0]), float(img[i0 + 1, j0 + 1])
    return (1 - fy) * ((1 - fx) * q00 + fx * q01) + fy * ((1 - fx) * q10 + fx * q11)


@njit
def sphere_ellipse(fx: float, fy: float, cx: float, cy: float, Cx: float, Cy: float,
                   Cz: float, r: float):
    """The image of a sphere (centre (Cx, Cy, Cz) m in the camera frame, radius r m): centre
    u, v px, half extents along u, v px, area px^2 and bounded (False: not a bounded
    ellipse; the numbers are then meaningless). Closed form of pixel_conic(sphere_cone(...))
    with conic_center and conic_area."""
    k2 = Cx * Cx + Cy * Cy + Cz * Cz - r * r  # Q = c c^T - k2 I, K^-1 = diag-affine
    ix, iy = 1.0 / fx, 1.0 / fy
    ox, oy = -cx / fx, -cy / fy
    q11, q12, q13 = Cx * Cx - k2, Cx * Cy, Cx * Cz
    q22, q23, q33 = Cy * Cy - k2, Cy * Cz, Cz * Cz - k2
    a11, a12, a22 = ix * ix * q11, ix * iy * q12, iy * iy * q22
    b1 = ix * (q11 * ox + q12 * oy + q13)
    b2 = iy * (q12 * ox + q22 * oy + q23)
    c = (ox * (q11 * ox + q12 * oy + q13) + oy * (q12 * ox + q22 * oy + q23)
         + (q13 * ox + q23 * oy + q33))
    if a11 < 0:  # normalize: A positive definite
        a11, a12, a22, b1, b2, c = -a11, -a12, -a22, -b1, -b2, -c
    det = a11 * a22 - a12 * a12
    eu = -(a22 * b1 - a12 * b2) / det
    ev = -(a11 * b2 - a12 * b1) / det
    k = a11 * eu * eu + 2 * a12 * eu * ev + a22 * ev * ev - c
    bounded = det > 0 and k > 0
    return (eu, ev, math.sqrt(k * a22 / det) if bounded else 0.0,
            math.sqrt(k * a11 / det) if bounded else 0.0,
            math.pi * k / math.sqrt(det) if bounded else 0.0, bounded)


@njit
def measure_mark(rows, cols, vals, depth, has_depth: bool, cam, prm, levels,
                 cone_correction: bool, win):
    """One mark from its classified pixels (rows, cols, vals) (P,), raster order: (reason,
    u, v, Z, area, held). The largest piece's level-set centre, its depth (the depth image
    bilinearly at the centre: the ball's front, Z = z + r m_z; without one, from its angular
    size), the border and fill tests against its predicted silhouette, and the occluder
    test. held: the search window win [u0, v0, u1, v1) (all -1: none) holds the region the
    tests look at (the silhouette and a 1.5 r_px + 2 px ring); u, v, Z are 0 unless the mark
    is VISIBLE and held."""
    fx, fy, cx, cy, W, H = cam[0], cam[1], cam[2], cam[3], int(cam[4]), int(cam[5])
    r = prm[P_RADIUS]
    min_area = int(prm[P_MIN_AREA])
    reason, area, in_main = main_piece(rows, cols, min_area)
    if reason != VISIBLE:
        return reason, 0.0, 0.0, 0.0, area, True
    mr, mc, mval = rows[in_main], cols[in_main], vals[in_main]
    u, v, status, tan2 = level_centre(mr, mc, mval, levels, min_area, cam, cone_correction,
                                      not has_depth)
    if status != 0:
        return OCCLUDED, 0.0, 0.0, 0.0, area, True
    # The ball's centre C (m, camera frame) on the ray through (u, v).
    rx, ry = (u - cx) / fx, (v - cy) / fy
    m_z = 1.0 / math.sqrt(rx * rx + ry * ry + 1.0)
    contour = 0.0
    if has_depth:
        z_s = bilinear(depth, u, v)
        good = np.isfinite(z_s)
        Zc = (z_s if good else 1.0) + r * m_z
        failed = NO_DEPTH
    else:
        ratio, contour = angular_radius_k(tan2, mval.max(), levels[0], prm[P_MIN_VALUE])
        good = 0.0 < ratio < 1.0
        Zc = r / (ratio if good else 1.0) * m_z
        failed = OCCLUDED
    Cx, Cy, Cz = rx * Zc, ry * Zc, Zc
    eu, ev, hu, hv, pred_area, bounded = sphere_ellipse(fx, fy, cx, cy, Cx, Cy, Cz, r)
    margin = prm[P_BORDER]
    border = (not bounded) or (eu - hu < margin) or (ev - hv < margin) \
        or (eu + hu > W - margin) or (ev + hv > H - margin)
    reason = VISIBLE
    if area < prm[P_MIN_FILL] * pred_area:
        reason = OCCLUDED
    if border:
        reason = BORDER
    if not good:
        reason = failed
    if reason != VISIBLE:
        eu = ev = hu = hv = pred_area = 0.0
    rad = math.sqrt(pred_area / math.pi) * 1.5 + 2.0
    # The region the tests may look at: the silhouette and a ring around it.
    lo_u, lo_v = int(max(0.0, math.floor(eu - rad))), int(max(0.0, math.floor(ev - rad)))
    hi_u, hi_v = int(min(float(W), math.ceil(eu + rad))), int(min(float(H), math.ceil(ev + rad)))
    held = True
    if win[0] >= 0:
        held = lo_u >= win[0] and lo_v >= win[1] and hi_u <= win[2] and hi_v <= win[3]
    if reason != VISIBLE or not held:
        return reason, 0.0, 0.0, 0.0, area, held
    # The occluder test reads only pixels whose centre's ray meets the ball: the
    # silhouette's bounding box, a pixel wider on each side, within that region.
    u0 = max(lo_u, int(math.floor(eu - hu)) - 1)
    v0 = max(lo_v, int(math.floor(ev - hv)) - 1)
    u1 = min(hi_u, int(math.ceil(eu + hu)) + 1)
    v1 = min(hi_v, int(math.ceil(ev + hv)) + 1)
    k2 = Cx * Cx + Cy * Cy + Cz * Cz - r * r
    if has_depth:
        tol = prm[P_OCC_TOL]
        for i in range(v0, v1):
            dy = (i + 0.5 - cy) / fy
            for j in range(u0, u1):
                dx = (j + 0.5 - cx) / fx  # the ray (dx, dy, 1): t = Z
                dc = dx * Cx + dy * Cy + Cz
                dd = dx * dx + dy * dy + 1.0
                disc = dc * dc - dd * k2
                if disc > 0.0 and depth[i, j] < (dc - math.sqrt(disc)) / dd - tol:
                    return OCCLUDED, 0.0, 0.0, 0.0, area, True
        return VISIBLE, u, v, Zc, area, True
    # By colour: every pixel whose centre lies INNER_MARGIN_PX inside the first level's
    # contour (the silhouette scaled by `contour`) is one of the blob's own pixels.
    scale = contour * (1.0 - INNER_MARGIN_PX / (contour * math.sqrt(pred_area / math.pi)))
    if not scale > 0.0:
        return VISIBLE, u, v, Zc, area, True
    w_box, h_box = max(u1 - u0, 0), max(v1 - v0, 0)
    mine = np.zeros((h_box, w_box), np.bool_)
    for p in range(len(mr)):
        if v0 <= mr[p] < v1 and u0 <= mc[p] < u1:
            mine[mr[p] - v0, mc[p] - u0] = True
    for i in range(v0, v1):
        for j in range(u0, u1):
            if mine[i - v0, j - u0]:
                continue
            du = (j + 0.5 - eu) / scale + eu  # the inner ellipse scaled out to the silhouette
            dv = (i + 0.5 - ev) / scale + ev
            dx, dy = (du - cx) / fx, (dv - cy) / fy
            dc = dx * Cx + dy * Cy + Cz
            if dc * dc - (dx * dx + dy * dy + 1.0) * k2 > 0.0:
                return OCCLUDED, 0.0, 0.0, 0.0, area, True
    return VISIBLE, u, v, Zc, area, True


@njit
def detect_kernel(rgb, depth, has_depth: bool, cam, prm, levels, cone_correction: bool,
                  n_marks: int, regions, has_regions: bool):
    """Every mark of a frame rgb (H, W, 3|4) uint8 (depth (H, W) m when has_depth):
    reason (n,), uv (n, 2) px, Z (n,) m, area (n,) px, searched_full (n,) bool.

    With has_regions, mark s is first searched for in its window regions[s] = [u0, v0, u1,
    v1) px (clipped to the image; skipped when narrower than 3 px): its own colour's pixels
    there, measured unless the blob reaches the window's edge (it may go on outside), kept
    when VISIBLE and the window holds the tests' region. Every other mark is searched for in
    the whole frame (classified once)."""
    H, W = rgb.shape[0], rgb.shape[1]
    reason = np.full(n_marks, MISSING, np.int64)
    uv = np.zeros((n_marks, 2))
    Z = np.zeros(n_marks)
    area = np.zeros(n_marks, np.int64)
    full = np.ones(n_marks, np.bool_)
    none = np.full(4, -1, np.int64)
    if has_regions:
        win = np.empty(4, np.int64)
        for s in range(n_marks):
            win[0], win[1] = max(regions[s, 0], 0), max(regions[s, 1], 0)
            win[2], win[3] = min(regions[s, 2], W), min(regions[s, 3], H)
            u0, v0, u1, v1 = win[0], win[1], win[2], win[3]
            if u1 - u0 < 3 or v1 - v0 < 3:
                continue
            rows, cols, _, vals = classify_window(rgb, v0, u0, v1, u1, s, prm, n_marks)
            if len(rows) == 0:
                continue
            if ((rows.min() == v0 and v0 > 0) or (cols.min() == u0 and u0 > 0)
                    or (rows.max() == v1 - 1 and v1 < H) or (cols.max() == u1 - 1 and u1 < W)):
                continue
            res = measure_mark(rows, cols, vals, depth, has_depth, cam, prm, levels,
                               cone_correction, win)
            if res[0] == VISIBLE and res[5]:
                reason[s], uv[s, 0], uv[s, 1], Z[s], area[s] = res[0], res[1], res[2], res[3], \
                    res[4]
                full[s] = False
    if full.any():
        rows, cols, ks, vals = classify_window(rgb, 0, 0, H, W, -1, prm, n_marks)
        for s in range(n_marks):
            if not full[s]:
                continue
            sel = ks == s
            if not sel.any():
                continue
            res = measure_mark(rows[sel], cols[sel], vals[sel], depth, has_depth, cam, prm,
                               levels, cone_correction, none)
            reason[s], uv[s, 0], uv[s, 1], Z[s], area[s] = res[0], res[1], res[2], res[3], \
                res[4]
    return reason, uv, Z, area, full
