"""Stereo rendering of the textured height field, vectorised with numpy and OpenCV.

Per pixel, the camera ray x(t) = c + t d (d = R_world_cam (u', v', 1), so t is the depth
along the optical axis) is intersected with the rendered ground z = H(x, y)
(:meth:`furrow.sim.terrain.Terrain.render_geometry`) by Newton iterations on
f(t) = c_z + t d_z - H(c_xy + t d_xy): first on every second pixel and row, started where the
ray meets the vehicle's own ground plane, then upsampled and re-solved at full resolution
wherever interpolation could be off by more than 5e-5 of the depth. Grazing rays over ridges
where Newton does not settle are bracketed on a geometric grid of depths and bisected.

The hit point's world (x, y) picks the colour from the class's texture (a mip atlas; trilinear
at the level of the pixel's ground footprint, so distant ground does not alias), modulated by
a large-scale brightness/chroma field, shaded by the ground's slope for the run's sun, and
faded into haze with distance; rays that miss the ground see the sky. Both cameras render
the same world-fixed scene from centres one baseline apart, so a ground point projects with
the disparity fx B / Z of its true depth. The rig may be off its calibration (issue 14):
the true baseline ``baseline_m`` differs from the calibration's, and the right camera's
principal point sits ``disparity_offset_px`` to the left of the calibrated one, so that the
rendered disparity is exactly fx B_true / Z + offset while the calibration stays nominal.
The left image is RGB, the right one grey, each with sensor noise drawn per frame.

Occlusion is handled only as far as the first root found goes: on this ground (slopes of a
few degrees, furrows parallel to the route) the camera, 0.8 m up and 20 deg down, sees no
self-occluding relief within a few metres; far grazing rays may take a root behind a ridge
crest (in the haze, below a pixel of disparity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from furrow.sim.seeding import stream
from furrow.sim.settings import SimSettings
from furrow.sim.terrain import BLEND_CONTACT_M, Terrain, spectral_tile
from furrow.sim.texture import (
    AMBIENT,
    LUMA,
    TextureTile,
    make_texture,
    sample_periodic,
    sample_texture,
    stack_tiles,
    texel_for,
)
from furrow.streams import StereoCalibration

__all__ = ["Lighting", "StereoRenderer"]

T_MAX_M = 60.0
"""Farthest ground rendered (depth along the optical axis, m); beyond it, sky and haze."""
HAZE_M = 35.0
"""Range at which ground contrast falls to 1/e (aerial perspective)."""
NEWTON_STEPS = 6
UPSAMPLE_TOL = 5e-5
SCAN_STEPS = 12
BISECTIONS = 10
SKY_HORIZON = np.array([196.0, 204.0, 210.0], np.float32)
SKY_ZENITH = np.array([118.0, 152.0, 200.0], np.float32)


@dataclass(frozen=True)
class Lighting:
    """Sun direction (world unit vector towards the sun), camera exposure gain, the diffuse
    share of the light ``ambient`` (0.45 clear sky, towards 1 overcast), the run's cloud
    cover (0-1: the share of the ground under cloud shadow, when they are drawn) and the
    light's colour after the camera's white balance, ``rgb_gain``."""

    sun_dir: np.ndarray
    exposure: float
    ambient: float = AMBIENT
    cloud: float = 0.0
    rgb_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @classmethod
    def random(cls, rng: np.random.Generator, settings: SimSettings | None = None) -> Lighting:
        """A morning-to-afternoon sun (elevation 35-65 deg, any azimuth) and exposure
        0.9-1.1: runs at different hours, as in the paper's data collection. With
        ``settings`` (issue 16): the elevation over ``sun_elevation_deg`` when
        ``sun_spread`` is on, and a cloud cover uniform in [0, ``cloud_cover_max``] that
        raises the diffuse share from 0.45 to 0.45 + 0.55 cover when ``cloud_cover`` is on,
        and white-balance gains when ``white_balance`` is on. The first three draws are those
        of before, so runs without them light the same."""
        lo, hi = 35.0, 65.0
        if settings is not None and settings.appearance_on("sun_spread"):
            lo, hi = settings.sun_elevation_deg
        el = math.radians(rng.uniform(lo, hi))
        az = rng.uniform(0.0, 2 * math.pi)
        sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        exposure = float(rng.uniform(0.9, 1.1))
        if settings is None:
            return cls(sun, exposure)
        ambient, cloud, gain = AMBIENT, 0.0, (1.0, 1.0, 1.0)
        if settings.appearance_on("cloud_cover"):
            cloud = float(rng.uniform(0.0, settings.cloud_cover_max))
            ambient = AMBIENT + (1.0 - AMBIENT) * cloud
        if settings.appearance_on("white_balance"):
            a = float(rng.uniform(-settings.white_balance_rb, settings.white_balance_rb))
            g = float(rng.uniform(-settings.white_balance_g, settings.white_balance_g))
            gain = (1.0 + a, 1.0 + g, 1.0 - a)
        return cls(sun, exposure, ambient, cloud, gain)


STRAW_RGB = np.array([205.0, 182.0, 128.0], np.float32)
"""Colour of dry crop residue (straw, stubble) patches (sRGB)."""


class StereoRenderer:
    """Render stereo pairs of ``terrain`` from a camera rigidly mounted on the body.

    Args:
        terrain: the ground.
        calibration: rectified pinhole calibration shared by both cameras.
        T_body_cam: 4x4 pose of the left camera's optical frame in the body frame.
        lighting: sun and exposure.
        seed: the run's seed: textures per class, and per-frame image noise (frame i is the
            same whenever it is rendered).
        noise_dn: std of the sensor noise in digital numbers.
        baseline_m: the rig's true baseline (m; default: the calibration's).
        disparity_offset_px: rendered disparity minus fx B_true / Z (px; default 0).
        settings: the run's settings, for the appearance effects of issue 16 (cloud shadows,
            moisture and straw patches, colour drift; default: none of them).
        frame_period_s: time between frames (s), for the cloud shadows' drift.
    """

    def __init__(
        self,
        terrain: Terrain,
        calibration: StereoCalibration,
        T_body_cam: np.ndarray,
        lighting: Lighting,
        seed: int,
        noise_dn: float = 1.5,
        baseline_m: float | None = None,
        disparity_offset_px: float = 0.0,
        settings: SimSettings | None = None,
        frame_period_s: float = 0.0,
    ) -> None:
        self.terrain, self.cal, self.lighting = terrain, calibration, lighting
        on = settings.appearance_on if settings is not None else (lambda _: False)
        self.settings, self.frame_period_s = settings, float(frame_period_s)
        self.baseline_m = float(calibration.baseline_m if baseline_m is None else baseline_m)
        self.disparity_offset_px = float(disparity_offset_px)
        self.T_body_cam = np.asarray(T_body_cam, float)
        self.seed, self.noise_dn = int(seed), float(noise_dn)
        w, h = calibration.width, calibration.height
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        # normalised image coordinates of every pixel (the ray is (u', v', 1) in the camera)
        self.u_n = ((u - calibration.cx) / calibration.fx).ravel().astype(np.float32)
        # the right camera: its principal point offset_px to the left (u_R = u_R,ideal - off)
        self.u_n_right = self.u_n
        if self.disparity_offset_px != 0.0:
            self.u_n_right = (
                ((u - calibration.cx + self.disparity_offset_px) / calibration.fx)
                .ravel()
                .astype(np.float32)
            )
        self.v_n = ((v - calibration.cy) / calibration.fy).ravel().astype(np.float32)
        # every second pixel and row (and the last ones), and maps back to full resolution
        ys = np.unique(np.r_[np.arange(0, h, 2), h - 1])
        xs = np.unique(np.r_[np.arange(0, w, 2), w - 1])
        self._sub = (ys[:, None] * w + xs[None, :]).ravel()
        self._sub_shape = (ys.size, xs.size)
        self._up_x = np.broadcast_to(
            np.interp(np.arange(w), xs, np.arange(xs.size)).astype(np.float32), (h, w)
        ).copy()
        self._up_y = np.broadcast_to(
            np.interp(np.arange(h), ys, np.arange(ys.size)).astype(np.float32)[:, None], (h, w)
        ).copy()
        # nearest ground the camera sees: the camera height over the bottom ray's sine
        cam_h = float(self.T_body_cam[2, 3])
        bottom = self.T_body_cam[:3, :3] @ np.array([0.0, self.v_n[-1], 1.0])
        near_range = cam_h / max(-bottom[2] / np.linalg.norm(bottom), 0.05)
        self.texel_m, self.tile_n = texel_for(near_range / calibration.fx)
        tiles: dict[int, TextureTile] = {}
        bare: dict[int, TextureTile] = {}
        patchy = on("element_patches")
        for c in terrain.classes_used:
            app = terrain.terrain_class(c).appearance
            rng = stream(seed, "texture", terrain.class_names[c])
            made = make_texture(
                app, rng, self.texel_m, self.tile_n, lighting.sun_dir, lighting.ambient, patchy
            )
            if patchy:
                tiles[c], bare[c] = made
            else:
                tiles[c] = made
        # large-scale brightness and chroma, 102 m period: hides the tile's repetition
        # (brightness, chroma) at 0.4 m texels, wavelengths 1.6-25 m
        self.macro = np.stack(
            [spectral_tile(stream(seed, "macro", k), 256, 0.4, 2.0, 1.6, 25.0) for k in "bc"],
            axis=-1,
        )
        self._pool = None
        # sensor noise: each image takes a window of this pool at an offset drawn for its
        # frame and camera (cheaper than fresh normals, and still deterministic per frame)
        self._noise = stream(seed, "image_noise").standard_normal(
            4 * w * h, dtype=np.float32
        ) * np.float32(self.noise_dn)
        # all classes in one atlas; slot[c] = class c's place in it
        used = terrain.classes_used
        # with element patches, the bare tiles follow the others: slot + len(used)
        self.atlas, self._slot_rows = stack_tiles(
            [tiles[c] for c in used] + [bare[c] for c in used if patchy]
        )
        self._slot = np.zeros(len(terrain.class_names), np.intp)
        self._slot[used] = np.arange(len(used))
        apps = [terrain.terrain_class(c).appearance for c in used]
        self._var = np.array([0.5 * a.variation for a in apps], np.float32)
        self._hue = np.array([a.hue_variation for a in apps], np.float32)
        self._base_luma = np.array([np.dot(a.base_rgb, LUMA) for a in apps], np.float32)
        self._appearance_fields(seed, apps, on)

    def _appearance_fields(self, seed: int, apps: list, on: Any) -> None:
        """The world-fixed fields of issue 16's appearance effects that are on (None when
        off): cloud shadows (1 m cells, 256 m period, wavelengths 15-80 m), colour drift
        (brightness, red-blue and green chroma; 1 m cells, wavelengths 4-60 m) and the
        moisture and straw patch fields (0.1 m cells, 51 m period, wavelengths 0.4-5 m and
        0.2-2 m) with each class's threshold for its share of the ground."""
        from scipy.special import ndtri

        self._cloud = self._drift = self._patches = self._elements = None
        if on("element_patches"):
            self._elements = spectral_tile(stream(seed, "element_cover"), 256, 0.25, 2.0, 1.0, 10.0)
            cover = np.clip([a.element_cover for a in apps], 1e-6, 1 - 1e-6)
            self._element_thr = ndtri(1.0 - cover).astype(np.float32)
            self._element_thr[np.asarray([a.element_cover for a in apps]) >= 1.0] = -np.inf
        s = self.settings
        if on("cloud_shadows") and self.lighting.cloud > 0:
            self._cloud = spectral_tile(stream(seed, "cloud"), 256, 1.0, 2.0, 15.0, 80.0)
            # threshold so that the cloud cover's share of the ground is shadowed; soft edges
            # over +-0.5 std of the field (several metres)
            self._cloud_thr = float(ndtri(1.0 - self.lighting.cloud))
            ang = stream(seed, "wind").uniform(0, 2 * np.pi)
            self._wind = s.cloud_wind_m_s * np.array([math.cos(ang), math.sin(ang)])
        if on("colour_drift"):
            self._drift = np.stack(
                [spectral_tile(stream(seed, "drift", k), 256, 1.0, 2.0, 4.0, 60.0) for k in "bcg"],
                axis=-1,
            ) * np.array(
                [s.colour_drift_brightness, s.colour_drift_chroma, 0.5 * s.colour_drift_chroma],
                np.float32,
            )
        if on("soil_patches"):
            self._patches = np.stack(
                [
                    spectral_tile(stream(seed, "moisture"), 512, 0.1, 2.0, 0.4, 5.0),
                    spectral_tile(stream(seed, "residue"), 512, 0.1, 2.0, 0.2, 2.0),
                ],
                axis=-1,
            )
            frac = np.array([[a.moisture_fraction, a.residue_fraction] for a in apps])
            self._patch_thr = ndtri(1.0 - np.clip(frac, 1e-6, 1 - 1e-6)).astype(np.float32)
            self._wet = np.float32(s.moisture_darkening)

    # ------------------------------------------------------------------ geometry
    def _rays(
        self, T_world_cam: np.ndarray, camera: int = 0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World ray directions (dx, dy, dz) of every pixel of camera 0 (left) or 1 (right),
        float32 (d = R (u', v', 1))."""
        R = T_world_cam[:3, :3].astype(np.float32)
        u, v = (self.u_n_right if camera == 1 else self.u_n), self.v_n
        return tuple(u * R[i, 0] + v * R[i, 1] + R[i, 2] for i in range(3))

    def raycast(
        self, T_world_cam: np.ndarray, T_world_body: np.ndarray, camera: int = 0
    ) -> dict[str, np.ndarray]:
        """Intersect every pixel's ray of camera 0 (left) or 1 (right) with the ground: depth
        ``t`` (m, along the optical axis), world ``x``, ``y`` of the hit, ground slopes ``zx``,
        ``zy``, ray directions ``dx``, ``dy``, ``dz`` and the ``hit`` mask (False: sky).

        The depth is solved on every second pixel and row first (from the vehicle's ground
        plane) and bilinearly upsampled with the ground slopes. Where the coarse depth's
        second differences say the interpolation may be off by more than
        :data:`UPSAMPLE_TOL` of the depth (0.01 px of disparity at 2 m), near the sky and
        where the coarse solve had to scan, every pixel is solved again from there.
        """
        f32 = np.float32
        c = T_world_cam[:3, 3]
        dx, dy, dz = self._rays(T_world_cam, camera)
        n_b = T_world_body[:3, 2].astype(f32)
        h0 = f32(n_b @ (T_world_body[:3, 3] - c).astype(f32))
        sub = self._sub
        sx, sy, sz = dx[sub], dy[sub], dz[sub]
        denom = sx * n_b[0] + sy * n_b[1] + sz * n_b[2]
        t = np.full(denom.shape, f32(T_MAX_M))
        down = denom < -1e-4
        t[down] = h0 / denom[down]
        np.clip(t, 0.05, T_MAX_M, out=t)
        ts, zxs, zys, _ = self._solve(c, sx, sy, sz, t, full_passes=2)
        ts, zxs, zys = (a.reshape(self._sub_shape) for a in (ts, zxs, zys))
        t, zx, zy = (
            cv2.remap(a, self._up_x, self._up_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            .ravel()
            .copy()
            for a in (ts, zxs, zys)
        )
        # curvature of the coarse depth (per coarse step): bilinear error ~ |second diff| / 8
        d2 = np.zeros_like(ts)
        d2[1:-1, :] = np.abs(ts[:-2, :] - 2 * ts[1:-1, :] + ts[2:, :])
        d2[:, 1:-1] = np.maximum(d2[:, 1:-1], np.abs(ts[:, :-2] - 2 * ts[:, 1:-1] + ts[:, 2:]))
        d2[[0, -1], :] = d2[[1, -2], :]
        d2[:, [0, -1]] = d2[:, [1, -2]]
        redo = ((d2 / 8 > UPSAMPLE_TOL * ts) & (ts < T_MAX_M * 1.1)).astype(np.uint8)
        redo = cv2.dilate(redo, np.ones((3, 3), np.uint8))
        redo = cv2.remap(redo, self._up_x, self._up_y, cv2.INTER_NEAREST).ravel()
        idx = np.flatnonzero(redo)
        n_bad = 0
        if idx.size:
            t[idx], zx[idx], zy[idx], n_bad = self._solve(
                c, dx[idx], dy[idx], dz[idx], t[idx], full_passes=1
            )
        hit = t < T_MAX_M
        cx, cy = f32(c[0]), f32(c[1])
        return {
            "t": t,
            "x": cx + t * dx,
            "y": cy + t * dy,
            "zx": zx,
            "zy": zy,
            "dx": dx,
            "dy": dy,
            "dz": dz,
            "hit": hit,
            "n_bad": n_bad,
        }

    def _solve(
        self,
        c: np.ndarray,
        dx: np.ndarray,
        dy: np.ndarray,
        dz: np.ndarray,
        t: np.ndarray,
        full_passes: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Roots t of c_z + t d_z = H(c_xy + t d_xy) from the guesses ``t``: Newton passes
        over all rays, then only over rays still moving by more than 1e-4 of their depth
        (0.05 px of disparity at 2 m). Rays where it does not settle (grazing rays over
        ridges) are scanned for their first point below ground on a geometric grid of depths
        and bisected; rays never below ground get ``1.2 T_MAX`` (sky). Returns t and the
        ground slopes at the roots, and the number of scanned rays."""
        f32 = np.float32
        cx, cy, cz = f32(c[0]), f32(c[1]), f32(c[2])
        t_lim = f32(1.2 * T_MAX_M)
        geom = self.terrain.render_geometry
        t_guess = t
        idx = np.arange(t.size)
        zx = zy = None
        for it in range(NEWTON_STEPS):
            full = it < full_passes
            if full:
                ta, ax, ay, az = t, dx, dy, dz
            else:
                ta, ax, ay, az = t[idx], dx[idx], dy[idx], dz[idx]
            z, gx, gy = geom(cx + ta * ax, cy + ta * ay)
            fp = az - gx * ax - gy * ay
            np.minimum(fp, -0.02, out=fp)
            t_new = ta - (cz + ta * az - z) / fp
            np.clip(t_new, 0.05, t_lim, out=t_new)
            moving = (np.abs(t_new - ta) > 1e-4 * ta) & (ta < t_lim)
            if full:
                if zx is None:
                    zx, zy = gx, gy
                else:
                    zx[:], zy[:] = gx, gy
                t = t_new
                if it == full_passes - 1:
                    idx = np.flatnonzero(moving)
            else:
                zx[idx], zy[idx], t[idx] = gx, gy, t_new
                idx = idx[moving]
            if idx.size == 0:
                break
        n_bad = int(idx.size)
        if n_bad:
            bx, by, bz = dx[idx], dy[idx], dz[idx]
            t0 = np.clip(0.5 * np.minimum(t_guess[idx], t[idx]), 0.3, T_MAX_M / 4)
            ratio = (t_lim / t0) ** f32(1.0 / SCAN_STEPS)
            a_ = t0.copy()
            b_ = np.full(idx.size, np.inf, f32)
            tk = t0.copy()
            for _ in range(SCAN_STEPS):
                tk = tk * ratio
                open_ = ~np.isfinite(b_)
                if not open_.any():
                    break
                z, _, _ = geom(cx + tk * bx, cy + tk * by)
                below = (cz + tk * bz - z <= 0) & open_
                b_ = np.where(below, tk, b_)
                a_ = np.where(open_ & ~below, tk, a_)
            found = np.isfinite(b_)
            for _ in range(BISECTIONS):
                mid = np.where(found, 0.5 * (a_ + b_), a_)
                z, _, _ = geom(cx + mid * bx, cy + mid * by)
                up = cz + mid * bz - z > 0
                a_ = np.where(up, mid, a_)
                b_ = np.where(up, b_, mid)
            tb = np.where(found, 0.5 * (a_ + b_), t_lim).astype(f32)
            t[idx] = tb
            _, zx[idx], zy[idx] = geom(cx + tb * bx, cy + tb * by)
        return t, zx, zy, n_bad

    def depth(self, T_world_body: np.ndarray, camera: int = 0) -> np.ndarray:
        """(H, W) true depth (m along the optical axis) seen by camera 0 (left) or 1 (right);
        NaN where the ray sees sky."""
        r = self.raycast(self.T_world_cam(T_world_body, camera), T_world_body, camera)
        out = np.where(r["hit"], r["t"], np.nan)
        return out.reshape(self.cal.height, self.cal.width)

    def T_world_cam(self, T_world_body: np.ndarray, camera: int = 0) -> np.ndarray:  # noqa: N802
        """4x4 pose of camera 0 (left) or 1 (right, the true baseline along the optical x
        axis)."""
        T = np.asarray(T_world_body, float) @ self.T_body_cam
        if camera == 1:
            T = T.copy()
            T[:3, 3] = T[:3, 3] + T[:3, 0] * self.baseline_m
        return T

    # ------------------------------------------------------------------ shading
    def _shade(self, r: dict[str, np.ndarray], grey: bool = False, frame: int = 0) -> np.ndarray:
        """Colour of every pixel (ground or sky) before noise: (N, 3) RGB, or (N,) luminance
        with ``grey``, float32."""
        f32 = np.float32
        hit = r["hit"]
        dx, dy, dz = r["dx"], r["dy"], r["dz"]
        horizon = SKY_HORIZON @ LUMA if grey else SKY_HORIZON
        zenith = SKY_ZENITH @ LUMA if grey else SKY_ZENITH
        out = np.empty((hit.size,) if grey else (hit.size, 3), f32)
        sky = np.flatnonzero(~hit)
        if sky.size:
            norm = np.sqrt(dx[sky] ** 2 + dy[sky] ** 2 + dz[sky] ** 2)
            elev = np.clip(dz[sky] / norm, 0.0, 1.0)  # the haze colour at the horizon
            out[sky] = horizon + (zenith - horizon) * (elev if grey else elev[:, None])
        idx = np.flatnonzero(hit)
        if idx.size == 0:
            return out
        x, y, t = r["x"][idx], r["y"][idx], r["t"][idx]
        zx, zy = r["zx"][idx], r["zy"][idx]
        ax, ay, az = dx[idx], dy[idx], dz[idx]
        d_norm = np.sqrt(ax * ax + ay * ay + az * az)
        rng_m = t * d_norm
        inv_n = 1.0 / np.sqrt(1.0 + zx * zx + zy * zy)
        # |cos| of the incidence: n = (-zx, -zy, 1) / |.|
        cos_inc = np.abs(az - zx * ax - zy * ay) * inv_n / d_norm
        footprint = rng_m / (f32(self.cal.fx) * np.maximum(cos_inc, 0.03))
        level = np.log2(np.maximum(footprint * f32(1.0 / self.texel_m), 1e-6)) - 0.5
        sun = self.lighting.sun_dir.astype(f32)
        lam = np.maximum((sun[2] - zx * sun[0] - zy * sun[1]) * inv_n, 0.0)
        if self._cloud is not None:
            lam *= 1.0 - self.cloud_shadow(x, y, frame)
        amb = self.lighting.ambient
        shade = (amb + (1 - amb) * lam) * f32(self.lighting.exposure / (amb + (1 - amb) * sun[2]))
        macro = sample_periodic(self.macro, 0.4, x, y)
        fields = self._fields(x, y)
        used = self.terrain.classes_used
        if len(used) == 1:
            ground = self._albedo(np.zeros(idx.size, np.intp), x, y, level, macro, grey, fields)
        else:
            # each pixel's class, one lookup in the stacked atlas for all; blend the two
            # classes only within 0.1 m of a boundary
            ca, cb, w = self.terrain.layout_blend(x, y, BLEND_CONTACT_M)
            first = w < 0.5
            slot = np.take(self._slot, np.where(first, ca, cb))
            ground = self._albedo(slot, x, y, level, macro, grey, fields)
            edge = np.flatnonzero((w > 0) & (w < 1) & (ca != cb))
            if edge.size:
                other = np.take(self._slot, np.where(first[edge], cb[edge], ca[edge]))
                fe = None if fields is None else fields[edge]
                col = self._albedo(other, x[edge], y[edge], level[edge], macro[edge], grey, fe)
                w_other = np.where(first[edge], w[edge], 1.0 - w[edge])
                ground[edge] += (col - ground[edge]) * (w_other if grey else w_other[:, None])
        # aerial perspective, faded fully into the haze before the ground is cut at T_MAX
        # (no artificial horizon edge)
        fade = np.clip((f32(T_MAX_M) - t) * f32(1.0 / (0.4 * T_MAX_M)), 0.0, 1.0)
        fog = np.exp(rng_m * f32(-1.0 / HAZE_M)) * fade * fade * (3 - 2 * fade)
        if self.lighting.rgb_gain != (1.0, 1.0, 1.0):
            wb = np.asarray(self.lighting.rgb_gain, f32)
            if grey:
                ground *= f32(wb @ LUMA)
            else:
                ground *= wb
        if grey:
            ground *= shade * fog
            ground += horizon * (1.0 - fog)
        else:
            ground *= (shade * fog)[:, None]
            ground += horizon * (1.0 - fog)[:, None]
        out[idx] = ground
        return out

    def cloud_shadow(self, x: np.ndarray, y: np.ndarray, frame: int = 0) -> np.ndarray:
        """Share of the direct sun the clouds take away at world points in frame ``frame``
        (0 without cloud shadows): the cloud field, moved with the wind, over the run's
        cover threshold, smoothstep over +-0.5 std, times ``cloud_shadow_depth``."""
        if self._cloud is None:
            return np.zeros(np.shape(x), np.float32)
        t = np.float32(frame * self.frame_period_s)
        c = sample_periodic(
            self._cloud, 1.0, x - np.float32(self._wind[0]) * t, y - np.float32(self._wind[1]) * t
        )
        u = np.clip(c - np.float32(self._cloud_thr) + np.float32(0.5), 0.0, 1.0)
        return u * u * (3 - 2 * u) * np.float32(self.settings.cloud_shadow_depth)

    def _fields(self, x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
        """(N, 5) float32 [drift brightness, drift red-blue, drift green, moisture field,
        straw field] at world points (zeros for the effects that are off), or None when all
        are off."""
        if self._drift is None and self._patches is None:
            return None
        out = np.zeros((np.size(x), 5), np.float32)
        if self._drift is not None:
            out[:, :3] = sample_periodic(self._drift, 1.0, x, y)
        if self._patches is not None:
            out[:, 3:] = sample_periodic(self._patches, 0.1, x, y)
        return out

    def _albedo(
        self,
        slot: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        level: np.ndarray,
        macro: np.ndarray,
        grey: bool = False,
        fields: np.ndarray | None = None,
    ) -> np.ndarray:
        """Albedo at world points of the classes in atlas ``slot`` (per point), (N, 3) or
        (N,) luminance with ``grey``: the class's texture at mip ``level``, modulated by the
        large-scale brightness (column 0 of ``macro``) and, in colour, chroma (column 1; its
        effect on luminance, under 1 DN, is left out of the grey image). With ``fields``
        (:meth:`_fields`, issue 16): the colour drift's brightness and chroma, then moisture
        patches (darker by ``moisture_darkening``, 30 % more saturated, luminance-neutral)
        and straw patches (60 % towards :data:`STRAW_RGB`, keeping the texture's relative
        brightness) where the class's share of each field is exceeded (soft over 0.8 std)."""
        base = None if len(self._slot_rows) == 1 else np.take(self._slot_rows, slot)
        col = sample_texture(self.atlas, x, y, level, grey, base)
        if self._elements is not None:
            thr = np.take(self._element_thr, slot)
            part = np.flatnonzero(np.isfinite(thr))
            if part.size:
                f = sample_periodic(self._elements, 0.25, x[part], y[part])
                u = np.clip((f - thr[part]) * np.float32(1.25) + np.float32(0.5), 0.0, 1.0)
                thin = u < 1.0
                part, u = part[thin], u[thin]
            if part.size:
                keep = u * u * (3 - 2 * u)
                rows = np.take(self._slot_rows, slot[part] + len(self._var))
                bare = sample_texture(self.atlas, x[part], y[part], level[part], grey, rows)
                mix = keep if grey else keep[:, None]
                col[part] = bare + (col[part] - bare) * mix
        gain = 1.0 + np.take(self._var, slot) * macro[:, 0]
        if fields is not None and self._drift is not None:
            gain = gain * np.maximum(1.0 + fields[:, 0], 0.2)
        sel = None
        if self._patches is not None and fields is not None:
            thr = np.take(self._patch_thr, slot, axis=0)
            u = np.clip((fields[:, 3:] - thr) * np.float32(1.25) + np.float32(0.5), 0.0, 1.0)
            sel = np.flatnonzero(u.max(axis=1) > 0)
            u = u[sel]
            patch = u * u * (3 - 2 * u)
            wet, straw = patch[:, 0], patch[:, 1] * np.float32(0.6)
            rel = (col[sel] if grey else col[sel] @ LUMA) / np.take(self._base_luma, slot[sel])
        if grey:
            col = col * gain
            if sel is not None and sel.size:
                c = col[sel] * (1.0 - self._wet * wet)
                c += (np.float32(STRAW_RGB @ LUMA) * rel * gain[sel] - c) * straw
                col[sel] = c
            return col
        chroma = np.take(self._hue, slot) * macro[:, 1]
        green = 1.0
        if fields is not None and self._drift is not None:
            chroma = chroma + fields[:, 1]
            green = 1.0 + fields[:, 2]
        col[:, 0] *= gain * (1.0 + chroma)
        col[:, 1] *= gain * green
        col[:, 2] *= gain * (1.0 - chroma)
        if sel is not None and sel.size:
            c = col[sel]
            lum = (c @ LUMA)[:, None]
            c = lum + (c - lum) * (1.0 + np.float32(0.3) * wet)[:, None]
            c *= (1.0 - self._wet * wet)[:, None]
            c += (STRAW_RGB[None, :] * (rel * gain[sel])[:, None] - c) * straw[:, None]
            col[sel] = c
        return col

    def ground_albedo(
        self, x: np.ndarray, y: np.ndarray, level: float | np.ndarray = 0.0
    ) -> np.ndarray:
        """(N, 3) float32 RGB albedo of the ground at world points x, y (m): the class
        texture at mip ``level`` (0 = finest, 5 mm texels at 640 px), with the large-scale
        brightness and chroma, blended across class boundaries - what the left camera sees
        before the sun's shading, haze and noise."""
        x = np.asarray(x, np.float32).ravel()
        y = np.asarray(y, np.float32).ravel()
        lev = np.broadcast_to(np.asarray(level, np.float32), x.shape).copy()
        macro = sample_periodic(self.macro, 0.4, x, y)
        fields = self._fields(x, y)
        ca, cb, w = self.terrain.layout_blend(x, y, BLEND_CONTACT_M)
        col = self._albedo(np.take(self._slot, ca), x, y, lev, macro, False, fields)
        edge = np.flatnonzero(ca != cb)
        if edge.size:
            fe = None if fields is None else fields[edge]
            other = self._albedo(
                np.take(self._slot, cb[edge]), x[edge], y[edge], lev[edge], macro[edge], False, fe
            )
            col[edge] += (other - col[edge]) * w[edge][:, None]
        return col

    def _camera_image(self, T_world_body: np.ndarray, cam: int, frame: int) -> np.ndarray:
        """Camera ``cam``'s uint8 image (0: left RGB (H, W, 3), 1: right grey (H, W))."""
        h, w = self.cal.height, self.cal.width
        r = self.raycast(self.T_world_cam(T_world_body, cam), T_world_body, cam)
        img = self._shade(r, grey=cam == 1, frame=frame)
        n = img.size
        off = int(
            stream(self.seed, "image_noise", f"{frame}/{cam}").integers(0, self._noise.size - n)
        )
        img += self._noise[off : off + n].reshape(img.shape)
        np.maximum(img, 0.0, out=img)
        out = cv2.convertScaleAbs(img)  # round half to even and saturate to uint8
        return out.reshape(h, w, 3) if cam == 0 else out.reshape(h, w)

    def camera_image(self, T_world_body: np.ndarray, camera: int = 0, frame: int = 0) -> np.ndarray:
        """One camera's uint8 image for the body pose ``T_world_body`` (4x4): camera 0 (left,
        (H, W, 3) RGB) or 1 (right, (H, W) grey), with the noise and cloud shadows of frame
        ``frame`` (the same pixels :meth:`render` gives)."""
        return self._camera_image(T_world_body, camera, frame)

    def render(self, T_world_body: np.ndarray, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Stereo pair for the body pose ``T_world_body`` (4x4): left (H, W, 3) RGB uint8 and
        right (H, W) grey uint8, with sensor noise drawn for frame index ``frame``. The two
        cameras render in two threads (numpy and OpenCV release the GIL)."""
        from concurrent.futures import ThreadPoolExecutor

        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="furrow-render")
        right = self._pool.submit(self._camera_image, T_world_body, 1, frame)
        left = self._camera_image(T_world_body, 0, frame)
        return left, right.result()
