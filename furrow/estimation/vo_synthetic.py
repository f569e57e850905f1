"""Synthetic stereo pairs with exact poses, for VO tests and benchmarks.

A ray-cast scene of textured planes (a ground plane, a far wall and two side walls) seen by
a pinhole stereo pair, optionally raw (distortion and a rotated right camera) so that the
rectification path is exercised. Frames: camera optical (x right, y down, z forward); the
world is the first left camera's frame, the ground is the plane ``y = camera_height_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from furrow.streams import StereoCalibration, StereoSequence

__all__ = ["SyntheticScene", "synthetic_sequence"]


def _texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """Multi-scale blurred noise in [0, 255], float32 (size, size)."""
    tex = np.zeros((size, size), np.float32)
    for sigma in (1.0, 2.5, 6.0, 15.0):
        n = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), sigma)
        tex += n / (n.std() + 1e-9)
    tex = np.tanh(tex / tex.std() * 1.2)  # blobs with sharp-ish edges: corners at every scale
    return (128 + 90 * tex).astype(np.float32)


def _bilinear(tex: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup in a texture tiled periodically (coordinates in texels)."""
    n = tex.shape[0]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    i0, j0 = np.mod(x0, n).astype(np.int64), np.mod(y0, n).astype(np.int64)
    i1, j1 = (i0 + 1) % n, (j0 + 1) % n
    top = tex[j0, i0] * (1 - fx) + tex[j0, i1] * fx
    bot = tex[j1, i0] * (1 - fx) + tex[j1, i1] * fx
    return top * (1 - fy) + bot * fy


def _trilinear(levels: list[np.ndarray], x: np.ndarray, y: np.ndarray, lod: np.ndarray):
    """Mip-mapped lookup: bilinear in the two pyramid levels around ``lod``, blended."""
    lod = np.clip(lod, 0, len(levels) - 1)
    lo = np.floor(lod).astype(int)
    frac = (lod - lo).astype(np.float32)
    out = np.zeros(x.shape, np.float32)
    for k in np.unique(lo):
        m = lo == k
        v0 = _bilinear(levels[k], x[m] / 2**k, y[m] / 2**k)
        k1 = min(k + 1, len(levels) - 1)
        v1 = _bilinear(levels[k1], x[m] / 2**k1, y[m] / 2**k1)
        out[m] = v0 * (1 - frac[m]) + v1 * frac[m]
    return out


@dataclass
class SyntheticScene:
    """Textured planes: ground ``y = camera_height_m``, wall ``z = wall_z_m``, side walls
    ``x = +-side_x_m``; ``texel_m`` is the texture resolution."""

    camera_height_m: float = 1.2
    wall_z_m: float = 40.0
    side_x_m: float = 7.0
    texel_m: float = 0.03
    seed: int = 0
    _tex: list[np.ndarray] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self._tex = []
        for _ in range(4):  # a mip-map pyramid per plane (anti-aliasing when minified)
            levels = [_texture(rng, 2048)]
            while levels[-1].shape[0] > 16:
                levels.append(cv2.pyrDown(levels[-1]))
            self._tex.append(levels)

    def render(
        self,
        T_world_cam: np.ndarray,  # noqa: N803
        K: np.ndarray,  # noqa: N803
        size: tuple[int, int],
        dist: np.ndarray | None = None,
    ) -> np.ndarray:
        """uint8 grey image (h, w) of the camera at ``T_world_cam`` with intrinsics ``K`` and
        optional OpenCV distortion ``dist``."""
        w, h = size
        f_px = float(K[0, 0])
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.column_stack([u.ravel(), v.ravel()])
        if dist is None:
            xy = (pix - K[:2, 2]) / np.diag(K)[:2]
        else:
            xy = cv2.undistortPoints(pix.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
        d = d_cam @ R.T
        best_t = np.full(len(d), np.inf)
        best_val = np.zeros(len(d), np.float32)
        planes = (
            (1, self.camera_height_m, (0, 2)),  # ground: coords x, z
            (2, self.wall_z_m, (0, 1)),
            (0, self.side_x_m, (2, 1)),
            (0, -self.side_x_m, (2, 1)),
        )
        for k, (axis, c, (a, b)) in enumerate(planes):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (c - o[axis]) / d[:, axis]
            ok = (t > 0.05) & (t < best_t)
            if not ok.any():
                continue
            p = o + t[ok, None] * d[ok]
            tex = self._tex[k]
            # pixel footprint on the plane (m): depth / f, stretched by the incidence angle
            dn = np.linalg.norm(d[ok], axis=1)
            cos_i = np.abs(d[ok, axis]) / dn
            foot = t[ok] * dn / f_px / np.maximum(cos_i, 0.05)
            best_t[ok] = t[ok]
            off = 0.5 * tex[0].shape[0]  # keep the visible area away from the tiling seam
            best_val[ok] = _trilinear(
                tex,
                p[:, a] / self.texel_m + off,
                p[:, b] / self.texel_m + off,
                np.log2(np.maximum(foot / self.texel_m, 1.0)),
            )
        img = best_val.reshape(h, w)
        img[~np.isfinite(best_t.reshape(h, w))] = 128.0
        return np.clip(img, 0, 255).astype(np.uint8)


def synthetic_sequence(
    T_world_cam: np.ndarray,  # noqa: N803
    *,
    rate_hz: float = 10.0,
    size: tuple[int, int] = (640, 480),
    f_px: float = 500.0,
    baseline_m: float = 0.12,
    noise_grey: float = 1.0,
    raw: bool = False,
    scene: SyntheticScene | None = None,
    seed: int = 0,
) -> StereoSequence:
    """A StereoSequence rendering the left camera at each pose ``T_world_cam`` (N, 4, 4).

    With ``raw=True`` the pair is unrectified: both cameras have radial distortion, the right
    one is rotated by about 0.5 deg and has a slightly different focal length; the calibration
    says ``rectified=False`` and carries K, D, R, T. Pairs are rendered lazily in ``load``.
    """
    scene = scene or SyntheticScene(seed=seed)
    w, h = size
    K1 = np.array([[f_px, 0, w / 2 - 0.5], [0, f_px, h / 2 - 0.5], [0, 0, 1.0]])
    T_lr = np.eye(4)  # right camera in the left camera frame
    T_lr[0, 3] = baseline_m
    if raw:
        K2 = K1.copy()
        K2[0, 0] *= 1.004
        K2[1, 1] *= 1.004
        K2[0, 2] += 3.0
        D1 = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
        D2 = np.array([-0.045, 0.008, 0.0, 0.0, 0.0])
        T_lr[:3, :3] = cv2.Rodrigues(np.radians([0.3, -0.4, 0.2]))[0]
        T_rl = np.linalg.inv(T_lr)  # left in right: x_r = R x_l + T
        calib = StereoCalibration(
            fx=f_px,
            fy=f_px,
            cx=K1[0, 2],
            cy=K1[1, 2],
            baseline_m=baseline_m,
            width=w,
            height=h,
            rectified=False,
            K_left=K1,
            D_left=D1,
            K_right=K2,
            D_right=D2,
            R=T_rl[:3, :3],
            T=T_rl[:3, 3],
        )
    else:
        K2, D1, D2 = K1, None, None
        calib = StereoCalibration(
            fx=f_px, fy=f_px, cx=K1[0, 2], cy=K1[1, 2], baseline_m=baseline_m, width=w, height=h
        )
    T_wc = np.asarray(T_world_cam, float)
    t_ns = np.round(np.arange(len(T_wc)) / rate_hz * 1e9).astype(np.int64)

    def load(i: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed * 100_003 + i)
        left = scene.render(T_wc[i], K1, size, D1)
        right = scene.render(T_wc[i] @ T_lr, K2, size, D2)
        out = []
        for img in (left, right):
            noisy = img.astype(np.float32) + rng.normal(0.0, noise_grey, img.shape)
            out.append(np.clip(noisy, 0, 255).astype(np.uint8))
        return out[0], out[1]

    return StereoSequence(t_ns=t_ns, calibration=calib, load=load)
