"""What moves the stereo VO's scale with the ground: a measurement per suspect, per terrain.

On the simulated runs (realism on: the rig's true baseline is 0.2 % off the calibration's and
its disparity carries an offset, sim_truth.json), for each terrain (the four ``train-*``
presets and the ``reference`` run on concrete, whose VO scale the calibration carries over):

- scale: the VO's keyframe step lengths over the truth's, and the scale error, that ratio
  over the one the baseline error alone gives (B_nominal / B_true) minus 1 (what does not
  cancel against the calibration on concrete);
- disparity offset: the truth (-offset: the VO's convention is true = measured + offset) and
  the VO's estimate (at the end of the run and its mean over the frames); the scale error
  re-measured with the offset fixed at its truth (``fixed-true``) and at zero;
- depth: the tracked points' disparities (percentiles) and, per disparity band, the step
  length of a refinement on that band's points alone over the truth's (an offset error e
  scales a band's steps by about -e / d; a scale that does not vary over the bands is a
  baseline-like error);
- matcher: against the renderer's depth maps at the keyframes, the measured disparity minus
  the true one (mean, by band, and by the true disparity's fractional part: pixel locking),
  the histogram of the measured disparities' fractional parts, and the share of matches off
  by more than 1 px that the checks let through (repeated texture along furrows), before and
  after the refinement; the tracked positions in the current frame against their true
  projection (KLT bias);
- keyframes: the scale error under other ``min_keyframe_motion_m``;
- substitution: at sampled keyframe steps, the refinement solved again with the frame's
  tracks, the keyframe's disparities or the frame's disparities replaced by their truth
  (the offset fixed at its truth): the measurement whose truth removes the scale error
  carries it (on ploughed it was the tracks: LK's shift came out short under the ground's
  expansion, estimation/affine_track.py).

Renders are cached (``--cache``: ``renders/`` as bench/calibration_sim.py keeps them, so the two
share them).

Run: ``.venv/bin/python bench/vo_scale_sim.py [--seeds 1] [--terrains train-dirt-road,...]
[--resolution 320x240] [--duration S] [--keyframe-m 0.1,0.2,0.4] [--cache DIR]
[--set FIELD=VALUE ...]``
(``--quick``: 5 s of dirt road and ploughed, seed 1, no keyframe variants)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import cv2
import numpy as np
from _common import add_vo_set_option, cache_dir, parse_args, vo_overrides
from _render_cache import cached_stereo

import furrow.estimation.vo as vo_mod
from furrow.estimation.vo import StereoVO
from furrow.estimation.vo_refine import refine_two_view, se3_inverse

TERRAINS = ("reference", "train-dirt-road", "train-unploughed", "train-gravel", "train-ploughed")
BANDS_PX = (0.0, 8.0, 16.0, 28.0, 40.0, 1e9)
"""Disparity bands at 320 px width (scaled with the width): 7.6, 3.8, 2.2 and 1.5 m."""
DEPTH_SAMPLES = 40
"""Keyframes whose depth maps are rendered for the matcher's figures."""


@dataclasses.dataclass
class Capture:
    frame: int
    args: tuple
    kwargs: dict
    result: object


def run_vo_captured(stereo, cfg) -> tuple[object, dict[int, Capture]]:
    """VO over ``stereo`` with every refinement's inputs and result kept (the last per frame)."""
    vo = StereoVO(stereo.calibration, cfg)
    caps: dict[int, Capture] = {}
    orig = vo_mod.refine_two_view

    def wrapped(*args, **kwargs):
        res = orig(*args, **kwargs)
        caps[vo._n - 1] = Capture(vo._n - 1, args, kwargs, res)
        return res

    vo_mod.refine_two_view = wrapped
    try:
        for t_ns, left, right in stereo:
            vo.process(t_ns, left, right)
    finally:
        vo_mod.refine_two_view = orig
    return vo.result(), caps


def truth_steps(sim, res) -> np.ndarray:
    """(M, 4, 4) true camera motions of the VO's keyframe motions."""
    T_bc = sim.config.sensors.T_body_cam()
    Twc = [sim.T_world_body(float(sim.camera_t_s[i])) @ T_bc for i in res.frame_index]
    return np.array([se3_inverse(Twc[m.from_keyframe]) @ Twc[m.to_keyframe] for m in res.motions])


def scale_ratio(res, Tt: np.ndarray) -> float:
    lv = sum(np.linalg.norm(m.T_from_to[:3, 3]) for m in res.motions)
    return float(lv / np.linalg.norm(Tt[:, :3, 3], axis=1).sum())


def band_ratios(res, caps, Tt, bands, K) -> list[tuple[float, int]]:
    """Per disparity band: sum of band-only refined step lengths over the truth's, points."""
    num = np.zeros(len(bands) - 1)
    den = np.zeros(len(bands) - 1)
    npts = np.zeros(len(bands) - 1, int)
    for m, T_true in zip(res.motions, Tt, strict=True):
        cap = caps.get(int(res.frame_index[m.to_keyframe]))
        if cap is None:
            continue
        z_ref, z_cur, _X0, _T0, _K = cap.args[:5]
        r = cap.result
        a = r.inliers
        d = z_ref[:, 0] - z_ref[:, 1] + r.disparity_offset_px
        kw = dict(cap.kwargs)
        kw.update(
            estimate_disparity_offset=False,
            disparity_offset_px=r.disparity_offset_px,
            sigmas_px=r.sigmas_px,
            sigmas_init_px=None,
        )
        for b in range(len(bands) - 1):
            sel = a & (d >= bands[b]) & (d < bands[b + 1])
            if sel.sum() < 10:
                continue
            rb = refine_two_view(z_ref[sel], z_cur[sel], r.points_ref[sel], r.T_ref_cur, K, **kw)
            if rb.inliers.sum() < 10:
                continue
            num[b] += np.linalg.norm(rb.T_ref_cur[:3, 3])
            den[b] += np.linalg.norm(T_true[:3, 3])
            npts[b] += int(sel.sum())
    return [
        (num[b] / den[b] if den[b] > 0 else float("nan"), int(npts[b])) for b in range(len(num))
    ]


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    m = uv.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR).ravel()


def _sampled_steps(res, caps, n_samples: int):
    """(keyframe frame, current frame, captured refinement) of up to ``n_samples`` keyframe
    steps spread evenly over the run, those whose refinement was captured."""
    motions = res.motions
    pick = np.unique(np.linspace(0, len(motions) - 1, min(n_samples, len(motions))).astype(int))
    for k in pick:
        m = motions[k]
        fr, fc = int(res.frame_index[m.from_keyframe]), int(res.frame_index[m.to_keyframe])
        cap = caps.get(fc)
        if cap is not None:
            yield fr, fc, cap


def _true_reprojection(sim, K, T_bc, z_ref: np.ndarray, fr: int, fc: int):
    """The keyframe ``fr``'s observations ``z_ref`` (u_left, u_right, v) under the truth:
    their depth from the renderer's depth map ``Zr``, the true camera motion ``T`` from frame
    ``fr`` to ``fc``, the points in frame ``fc``'s camera ``P`` and their projection there
    ``uv_t`` (where a perfect track would put them)."""
    Twr = sim.T_world_body(float(sim.camera_t_s[fr]))
    Twc = sim.T_world_body(float(sim.camera_t_s[fc]))
    Zr = _sample(sim.renderer.depth(Twr, 0), z_ref[:, [0, 2]])
    X = np.column_stack([(z_ref[:, 0] - K.cx) * Zr / K.fx, (z_ref[:, 2] - K.cy) * Zr / K.fy, Zr])
    T = se3_inverse(Twr @ T_bc) @ (Twc @ T_bc)
    P = (X - T[:3, 3]) @ T[:3, :3]
    uv_t = np.column_stack([K.fx * P[:, 0] / P[:, 2] + K.cx, K.fy * P[:, 1] / P[:, 2] + K.cy])
    return Zr, T, P, uv_t


def matcher_figures(sim, res, caps, truth, K, n_samples: int) -> dict[str, np.ndarray]:
    """Measured minus true disparity of the keyframes' points (reference side of each step and
    current side), the track errors, from the renderer's depth maps at a sample of steps."""
    T_bc = sim.config.sensors.T_body_cam()
    fxb = K.fx * truth.baseline_true_m
    off = truth.disparity_offset_px
    out: dict[str, list] = {k: [] for k in ("d_meas", "d_true", "inlier", "track_err", "cur_err")}
    for fr, fc, cap in _sampled_steps(res, caps, n_samples):
        z_ref, z_cur = cap.args[0], cap.args[1]
        Zr, _, P, uv_t = _true_reprojection(sim, K, T_bc, z_ref, fr, fc)
        dt = fxb / Zr + off
        dm = z_ref[:, 0] - z_ref[:, 1]
        out["d_meas"].append(dm)
        out["d_true"].append(dt)
        out["inlier"].append(cap.result.inliers)
        out["track_err"].append(z_cur[:, [0, 2]] - uv_t)
        Twc = sim.T_world_body(float(sim.camera_t_s[fc]))
        Zc = _sample(sim.renderer.depth(Twc, 0), z_cur[:, [0, 2]])
        ok = np.isfinite(z_cur[:, 1])
        e = np.full(len(Zc), np.nan)
        e[ok] = (z_cur[ok, 0] - z_cur[ok, 1]) - (fxb / Zc[ok] + off)
        out["cur_err"].append(e)
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}


def substitution_figures(
    sim, res, caps, truth, K, n_samples: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Which measurement carries the scale error: at a sample of keyframe steps, the
    refinement solved again on its inliers with the offset fixed at its truth and one kind of
    observation replaced by its truth from the renderer's depth map (``tracks``: the frame's
    left positions, keeping each point's measured disparity; ``ref disparity``: the
    keyframe's; ``cur disparity``: the frame's), and with all of them (``all true``, which
    must give 0); returns the scale error (summed step lengths over the truth's, over the
    baseline's ratio, minus 1) per variant, and per variant the offset each step estimates
    when it is left free (a 1 px prior at 0), combined over the steps by inverse variance:
    the measurement whose truth brings the offset to its truth is the one that pulls it."""
    T_bc = sim.config.sensors.T_body_cam()
    fxb = K.fx * truth.baseline_true_m
    off = truth.disparity_offset_px
    base = truth.baseline_nominal_m / truth.baseline_true_m
    names = ("measured", "tracks", "ref disparity", "cur disparity", "all true")
    num = dict.fromkeys(names, 0.0)
    off_num = dict.fromkeys(names, 0.0)
    off_den = dict.fromkeys(names, 0.0)
    den = 0.0
    for fr, fc, cap in _sampled_steps(res, caps, n_samples):
        r = cap.result
        a = r.inliers & np.isfinite(cap.args[1][:, 1])
        z_ref, z_cur = cap.args[0][a], cap.args[1][a]
        Zr, T, P, uv_t = _true_reprojection(sim, K, T_bc, z_ref, fr, fc)
        ok = np.isfinite(P[:, 2]) & (P[:, 2] > 0.3)
        if ok.sum() < 20:
            continue
        z_ref, z_cur, P, Zr, uv_t = z_ref[ok], z_cur[ok], P[ok], Zr[ok], uv_t[ok]
        d_ref, d_cur = fxb / Zr + off, fxb / P[:, 2] + off

        def with_(z, u=None, d=None):
            z = z.copy()
            dm = z[:, 0] - z[:, 1]
            if u is not None:
                z[:, 0], z[:, 2] = u[:, 0], u[:, 1]
            z[:, 1] = z[:, 0] - (dm if d is None else d)
            return z

        variants = {
            "measured": (z_ref, z_cur),
            "tracks": (z_ref, with_(z_cur, u=uv_t)),
            "ref disparity": (with_(z_ref, d=d_ref), z_cur),
            "cur disparity": (z_ref, with_(z_cur, d=d_cur)),
            "all true": (with_(z_ref, d=d_ref), with_(z_cur, u=uv_t, d=d_cur)),
        }
        kw = dict(cap.kwargs)
        kw.update(
            estimate_disparity_offset=False,
            disparity_offset_px=-off,
            sigmas_px=r.sigmas_px,
            sigmas_init_px=None,
        )
        X0 = r.points_ref[a][ok]
        den += float(np.linalg.norm(T[:3, 3]))
        kw_free = dict(
            kw,
            estimate_disparity_offset=True,
            disparity_offset_px=0.0,
            disparity_offset_prior_sigma_px=1.0,
        )
        for name, (zr, zc) in variants.items():
            rb = refine_two_view(zr, zc, X0, r.T_ref_cur, K, **kw)
            num[name] += float(np.linalg.norm(rb.T_ref_cur[:3, 3]))
            rf = refine_two_view(zr, zc, X0, r.T_ref_cur, K, **kw_free)
            if np.isfinite(rf.disparity_offset_sigma_px) and rf.disparity_offset_sigma_px > 0:
                w = rf.disparity_offset_sigma_px**-2
                off_num[name] += w * rf.disparity_offset_px
                off_den[name] += w
    scale = {n: (num[n] / den / base - 1.0 if den > 0 else float("nan")) for n in names}
    offset = {n: (off_num[n] / off_den[n] if off_den[n] > 0 else float("nan")) for n in names}
    return scale, offset


def print_matcher(f: dict[str, np.ndarray], bands) -> None:
    e = f["d_meas"] - f["d_true"]
    ok = np.isfinite(e)
    e, dm, dt, inl = e[ok], f["d_meas"][ok], f["d_true"][ok], f["inlier"][ok]
    if e.size == 0:
        print("    matcher: no sampled points")
        return
    good = np.abs(e) <= 1.0
    print(
        f"    matcher, reference side ({e.size} points): disparity error mean "
        f"{np.mean(e[good]):+.4f} px, "
        f"median {np.median(e):+.4f} px, sd {np.std(e[good]):.3f} px; off by > 1 px: "
        f"{100 * np.mean(~good):.2f} % of the matches, {100 * np.mean(~good[inl]):.2f} % "
        "of the refinement's inliers"
    )
    band = ["    error by band:"]
    for b in range(len(bands) - 1):
        s = good & (dt >= bands[b]) & (dt < bands[b + 1])
        if s.sum() >= 10:
            band.append(f"{bands[b]:.0f}-{min(bands[b + 1], 999):.0f} px {np.mean(e[s]):+.4f}")
    print("  ".join(band))
    fr_t = dt - np.floor(dt)
    fr_m = dm - np.floor(dm)
    bins = np.linspace(0, 1, 11)
    hist = np.histogram(fr_m[good], bins)[0]
    hist = hist / max(hist.sum(), 1) * 10.0
    print(
        "    fraction of measured disparity, density (1 = flat): "
        + " ".join(f"{h:.2f}" for h in hist)
    )
    lock = []
    for i in range(5):
        s = good & (fr_t >= i / 5) & (fr_t < (i + 1) / 5)
        lock.append(np.mean(e[s]) if s.sum() >= 10 else float("nan"))
    print(
        "    error by the true disparity's fraction (0-.2 .. .8-1): "
        + " ".join(f"{x:+.4f}" for x in lock)
        + f"  (pixel locking amplitude {(np.nanmax(lock) - np.nanmin(lock)) / 2:.4f} px)"
    )
    ce = f["cur_err"][np.isfinite(f["cur_err"])]
    cg = np.abs(ce) <= 1.0
    te = f["track_err"][ok]
    tg = np.linalg.norm(te, axis=1) <= 1.0
    print(
        f"    current side: disparity error mean {np.mean(ce[cg]):+.4f} px (off > 1 px "
        f"{100 * np.mean(~cg):.2f} %); track error mean u {np.mean(te[tg, 0]):+.4f} v "
        f"{np.mean(te[tg, 1]):+.4f} px, sd {np.std(te[tg], axis=0).mean():.3f} px, "
        f"off > 1 px {100 * np.mean(~tg):.2f} %"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--terrains", default=",".join(TERRAINS))
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--duration", type=float, default=None, help="cut the runs (s)")
    ap.add_argument("--keyframe-m", default="0.1,0.4", help="other min_keyframe_motion_m")
    ap.add_argument("--depth-samples", type=int, default=DEPTH_SAMPLES)
    ap.add_argument("--cache", default=str(cache_dir("furrow_calibration_sim")))
    add_vo_set_option(ap)
    args = parse_args(
        ap,
        {
            "terrains": "train-dirt-road,train-ploughed",
            "duration": 5.0,
            "keyframe_m": "",
            "depth_samples": 8,
        },
    )
    from furrow.jobs.simulate import parse_resolution
    from furrow.sim.simulate import build_run

    res_px = parse_resolution(args.resolution)
    bands = tuple(b * res_px[0] / 320.0 for b in BANDS_PX)
    seeds = (
        [int(s) for s in args.seeds.replace("-", ",").split(",")]
        if "-" not in args.seeds
        else list(range(int(args.seeds.split("-")[0]), int(args.seeds.split("-")[1]) + 1))
    )
    overrides = vo_overrides(args.set)
    print(f"load average at start: {open('/proc/loadavg').read().split()[0]}")
    if overrides:
        print(f"VO settings changed: {overrides}")
    summary = []
    for seed in seeds:
        for route in args.terrains.split(","):
            t0 = time.perf_counter()
            sim = build_run(route, seed, args.duration, res_px, images=True)
            stereo = cached_stereo(sim, route, seed, res_px, args.duration, Path(args.cache))
            truth = sim.truth
            cfg = sim.config.vo.model_validate({**sim.config.vo.model_dump(), **overrides})
            res, caps = run_vo_captured(stereo, cfg)
            t_vo = time.perf_counter() - t0
            K = vo_mod.Rectifier.from_calibration(stereo.calibration).intrinsics
            Tt = truth_steps(sim, res)
            base = truth.baseline_nominal_m / truth.baseline_true_m
            ratio = scale_ratio(res, Tt)
            err = ratio / base - 1.0
            deltas = np.array([q.disparity_offset_px for q in res.quality if not q.failed])
            d_all = np.concatenate(
                [
                    c.args[0][c.result.inliers, 0] - c.args[0][c.result.inliers, 1]
                    for c in caps.values()
                ]
            )
            print(
                f"\n{route} seed {seed}: {len(res.quality)} pairs, {len(res)} keyframes, "
                f"{res.n_failed} failed, truth travelled "
                f"{np.linalg.norm(Tt[:, :3, 3], axis=1).sum():.2f} m"
            )
            print(
                f"    scale: VO/truth {ratio:.5f}, baseline alone {base:.5f}: scale error "
                f"{100 * err:+.3f} %"
            )
            print(
                f"    disparity offset: true {-truth.disparity_offset_px:+.4f} px, estimated "
                f"{deltas[-1]:+.4f} px at the end, {np.mean(deltas):+.4f} px mean over the frames"
            )
            q = np.percentile(d_all, [5, 25, 50, 75, 95])
            print(
                "    tracked disparities (px) 5/25/50/75/95 %: "
                + " ".join(f"{x:.1f}" for x in q)
                + f"  (depth {K.fx * K.baseline_m / q[2]:.2f} m at the median)"
            )
            br = band_ratios(res, caps, Tt, bands, K)
            print(
                "    step ratio by band / baseline alone - 1: "
                + "  ".join(
                    f"{bands[b]:.0f}-{min(bands[b + 1], 999):.0f} px "
                    f"{100 * (r / base - 1):+.3f} % ({n})"
                    for b, (r, n) in enumerate(br)
                )
            )
            fixed = {}
            for name, dlt in (("fixed-true", -truth.disparity_offset_px), ("fixed-0", 0.0)):
                c2 = cfg.model_copy(
                    update={"estimate_disparity_offset": False, "disparity_offset_px": dlt}
                )
                r2, _ = run_vo_captured(stereo, c2)
                fixed[name] = scale_ratio(r2, truth_steps(sim, r2)) / base - 1.0
            print(
                "    scale error with the offset "
                + ", ".join(f"{k} {100 * v:+.3f} %" for k, v in fixed.items())
            )
            kf = {}
            for km in [float(x) for x in args.keyframe_m.split(",") if x]:
                c3 = cfg.model_copy(update={"min_keyframe_motion_m": km})
                r3, _ = run_vo_captured(stereo, c3)
                kf[km] = scale_ratio(r3, truth_steps(sim, r3)) / base - 1.0
            if kf:
                print(
                    "    keyframes: scale error at min_keyframe_motion_m "
                    f"{cfg.min_keyframe_motion_m:g} "
                    f"{100 * err:+.3f} %, "
                    + ", ".join(f"{k:g} {100 * v:+.3f} %" for k, v in kf.items())
                )
            f = matcher_figures(sim, res, caps, truth, K, args.depth_samples)
            print_matcher(f, bands)
            sub, sub_off = substitution_figures(sim, res, caps, truth, K, args.depth_samples)
            print(
                "    scale error with one kind of observation from the truth (offset at its "
                "truth, sampled steps): "
                + ", ".join(f"{k} {100 * v:+.3f} %" for k, v in sub.items())
            )
            print(
                f"    offset left free at the same steps (truth {-truth.disparity_offset_px:+.4f} "
                "px): " + ", ".join(f"{k} {v:+.4f} px" for k, v in sub_off.items())
            )
            print(
                f"    ({time.perf_counter() - t0:.0f} s, VO {t_vo:.0f} s incl. rendering when not "
                "cached)",
                flush=True,
            )
            summary.append(
                (seed, route, -truth.disparity_offset_px, deltas[-1], err, fixed["fixed-true"])
            )
    print("\n== per terrain: true and estimated offset, scale error ==")
    names = sorted(
        {s[1] for s in summary}, key=lambda r: TERRAINS.index(r) if r in TERRAINS else 99
    )
    errs = []
    for r in names:
        g = [s for s in summary if s[1] == r]
        e = np.mean([s[4] for s in g])
        errs.append(e)
        print(
            f"  {r:<17} offset true {np.mean([s[2] for s in g]):+.4f} px  estimated "
            f"{np.mean([s[3] for s in g]):+.4f} px  scale error {100 * e:+.3f} %  "
            f"(offset fixed at its truth {100 * np.mean([s[5] for s in g]):+.3f} %)"
        )
    print(
        "  scale error spread across terrains "
        f"{100 * (max(errs) - min(errs)):.3f} % (target <= 0.1 %)"
    )
    print(f"load average at end: {open('/proc/loadavg').read().split()[0]}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
