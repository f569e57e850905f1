"""Causes of a VO scale that moves with the ground (issue 26), each on a small synthetic case
that shows it: lost tracks under a change of exposure (the simulated concrete: the high-pass
filter before tracking), and motions made with an unsettled disparity-offset estimate (the
back-correction to the final estimate, through the refinement's pose-per-offset gain)."""

from __future__ import annotations

import cv2
import numpy as np

from furrow.estimation.stereo_frontend import detect_bucketed, highpass, track_klt
from furrow.estimation.vo_refine import (
    StereoIntrinsics,
    refine_two_view,
    se3_exp,
    triangulate,
)

K = StereoIntrinsics(500.0, 500.0, 320.0, 240.0, 0.3)


def _texture(rng, h=240, w=320):
    """Bright, low-contrast cellular texture like the simulated concrete."""
    n = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 1.5)
    return 190.0 + 12.0 * n / n.std()


def _shift(img, dx, dy):
    """The image moved by (dx, dy) px, exactly (a phase shift: the texture is periodic)."""
    f = np.fft.fft2(img)
    ky = np.fft.fftfreq(img.shape[0])[:, None]
    kx = np.fft.fftfreq(img.shape[1])[None, :]
    return np.real(np.fft.ifft2(f * np.exp(-2j * np.pi * (kx * dx + ky * dy))))


def test_highpass_keeps_tracks_through_a_change_of_exposure():
    """A frame 8 % brighter with a smooth shadow across it, shifted (1.3, 0.6) px: on raw
    grey values most corners fail the forward-backward check; on the high-passed images they
    are tracked, to the shift."""
    rng = np.random.default_rng(3)
    a = _texture(rng)
    h, w = a.shape
    shade = 1.08 + 0.06 * np.cos(np.linspace(0, np.pi, w))[None, :] * np.ones((h, 1))
    b = _shift(a, 1.3, 0.6) * shade
    A = np.clip(a, 0, 255).astype(np.uint8)
    B = np.clip(b, 0, 255).astype(np.uint8)
    uv = detect_bucketed(A, np.zeros((0, 2)), bucket_px=40, per_bucket=6, fast_threshold=10)
    assert uv.shape[0] > 100
    _, ok_raw = track_klt(A, B, uv, window_px=9, levels=2, back_check_px=0.3)
    p, ok_hp = track_klt(
        highpass(A, 5.0), highpass(B, 5.0), uv, window_px=9, levels=2, back_check_px=0.3
    )
    print(f"\ntracked: raw {ok_raw.mean():.2f}, high-passed {ok_hp.mean():.2f}")
    assert ok_hp.mean() > 0.8 and ok_hp.mean() > ok_raw.mean() + 0.3
    err = p[ok_hp] - uv[ok_hp] - np.array([1.3, 0.6])
    assert np.abs(np.median(err, axis=0)).max() < 0.02


def test_highpass_leaves_a_disparity_unchanged():
    """The filter is linear and shift-invariant: a stereo match on the filtered pair keeps
    its disparity (no sub-pixel bias)."""
    rng = np.random.default_rng(4)
    a = _texture(rng)
    A = np.clip(a, 0, 255).astype(np.uint8)
    B = np.clip(_shift(a, -7.25, 0.0), 0, 255).astype(np.uint8)  # disparity 7.25 px
    uv = detect_bucketed(A, np.zeros((0, 2)), bucket_px=40, per_bucket=6, fast_threshold=10)
    uv = uv[(uv[:, 0] > 20) & (uv[:, 0] < 300)]
    guess = uv - np.array([7.0, 0.0], np.float32)
    p0, ok0 = track_klt(A, B, uv, guess, window_px=9, levels=1)
    p1, ok1 = track_klt(highpass(A, 5.0), highpass(B, 5.0), uv, guess, window_px=9, levels=1)
    ok = ok0 & ok1
    d0 = np.median(uv[ok, 0] - p0[ok, 0])
    d1 = np.median(uv[ok, 0] - p1[ok, 0])
    print(f"\ndisparity (true 7.25): raw {d0:.4f}, high-passed {d1:.4f} px")
    assert abs(d1 - 7.25) < 0.02 and abs(d1 - d0) < 0.02


def _two_view(rng, offset_px=0.15, n=300):
    X = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(0.5, 1.5, n), rng.uniform(2, 12, n)])
    T = se3_exp(np.array([0.001, -0.002, 0.0005, 0.01, -0.005, 0.25]))
    P = (X - T[:3, 3]) @ T[:3, :3]
    out = []
    for Y in (X, P):
        u = K.fx * Y[:, 0] / Y[:, 2] + K.cx + rng.normal(0, 0.1, n)
        d = K.fx * K.baseline_m / Y[:, 2] - offset_px + rng.normal(0, 0.1, n)  # measured short
        v = K.fy * Y[:, 1] / Y[:, 2] + K.cy + rng.normal(0, 0.1, n)
        out.append(np.column_stack([u, u - d, v]))
    return X, T, out[0], out[1]


def test_offset_gain_moves_the_pose_as_a_solve_at_another_offset():
    """A step refined with the offset estimated, then moved to another offset by its gain,
    matches the step refined with that offset held fixed: what the back-correction of the
    motions made before the offset's estimate settled relies on."""
    rng = np.random.default_rng(8)
    X, T_true, z_ref, z_cur = _two_view(rng)
    X0 = triangulate(z_ref[:, 0], z_ref[:, 1], z_ref[:, 2], K)
    T0 = se3_exp(np.r_[0, 0, 0, 0, 0, 0.2])
    est = refine_two_view(
        z_ref,
        z_cur,
        X0,
        T0,
        K,
        estimate_disparity_offset=True,
        disparity_offset_prior_sigma_px=0.05,
        disparity_offset_px=0.0,
        sigmas_px=(0.1,) * 6,
    )
    assert est.offset_gain is not None and est.offset_gain.shape == (6,)
    for target in (0.15, 0.3):
        fixed = refine_two_view(
            z_ref, z_cur, X0, T0, K, disparity_offset_px=target, sigmas_px=(0.1,) * 6
        )
        moved = est.T_ref_cur @ se3_exp(est.offset_gain * (target - est.disparity_offset_px))
        gap = np.linalg.norm(moved[:3, 3] - fixed.T_ref_cur[:3, 3])
        moved_by = np.linalg.norm(est.T_ref_cur[:3, 3] - fixed.T_ref_cur[:3, 3])
        print(
            f"\noffset {target}: solve moved {moved_by * 1e3:.3f} mm, "
            f"gain's residual {gap * 1e3:.4f} mm"
        )
        assert moved_by > 2e-4  # the offset matters to the step
        assert gap < 0.1 * moved_by


def test_window_bias_correction_removes_the_ground_disparity_bias():
    """A ground-like pair: the disparity grows 0.3 px per row and the texture's contrast
    grows toward the near (lower) rows, as haze and mip-mapping leave it. Lucas-Kanade's
    window returns the disparity at the texture's centroid, biased high; the window-bias
    correction takes the bias out."""
    from furrow.estimation.stereo_frontend import match_stereo

    rng = np.random.default_rng(6)
    h, w = 240, 320
    n = cv2.GaussianBlur(rng.standard_normal((h, w + 80)).astype(np.float32), (0, 0), 1.2)
    contrast = np.exp((np.arange(h) - h / 2) / 30.0)[:, None]  # x1.35 every 9 rows
    tex = 128 + 25 * contrast * n / n.std()
    v = np.arange(h, dtype=np.float32)
    d_row = 8.0 + 0.3 * v  # disparity per row, px
    xs = np.arange(w, dtype=np.float32)[None, :] + 40
    left = cv2.remap(
        tex,
        np.broadcast_to(xs, (h, w)).astype(np.float32),
        np.broadcast_to(v[:, None], (h, w)).astype(np.float32),
        cv2.INTER_CUBIC,
    )
    right = cv2.remap(
        tex,
        (xs + d_row[:, None]).astype(np.float32),
        np.broadcast_to(v[:, None], (h, w)).astype(np.float32),
        cv2.INTER_CUBIC,
    )
    L = np.clip(left, 0, 255).astype(np.uint8)
    R = np.clip(right, 0, 255).astype(np.uint8)
    uv = detect_bucketed(L, np.zeros((0, 2)), bucket_px=30, per_bucket=8, fast_threshold=8)
    uv = uv[(uv[:, 1] > 80) & (uv[:, 1] < 160) & (uv[:, 0] > 90)]
    guess = d_row[np.rint(uv[:, 1]).astype(int)] + 0.5
    out = {}
    for corr in (False, True):
        u_r, ok = match_stereo(L, R, uv, guess, window_px=9, levels=1, bias_correction=corr)
        d_true = d_row[0] + 0.3 * uv[ok, 1]
        out[corr] = float(np.median((uv[ok, 0] - u_r[ok]) - d_true))
    print(f"\nmedian disparity error: raw {out[False]:+.4f} px, corrected {out[True]:+.4f} px")
    assert out[False] > 0.04  # the window's centroid sits in the near, high-contrast rows
    assert abs(out[True]) < 0.3 * out[False]
