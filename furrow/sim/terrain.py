"""The simulated ground: a height field, terrain classes laid along the route, and roughness.

Heights (world ENU, m) are the sum of

- the route's undulation (a few plane waves, analytic) and the segments' grades;
- furrows and ridges of classes that have them, running parallel to the route at lateral
  offset ``d`` from the centreline;
- random roughness per class (ISO 8608-style PSD, two periodic tiles: wavelengths above and
  below 16 cm), whose level is calibrated so that the paper's quarter-vehicle model gives
  the class's vertical-acceleration std at 0.5 m/s.

The first two are the rendered geometry (:meth:`Terrain.geometry`); the roughness, which
comes out at sub-millimetre to 2 mm, is felt by the wheels (:meth:`Terrain.wheel_heights`)
but not resolved by the stereo rig (0.05 px of disparity at 2 m), so it is not ray-cast.

Classes follow the route's segments by arc length; boundaries between classes are wavy
(a smooth random warp of about 0.1 m) and blended over 0.1 m for contact and colour and over
1 m for furrow heights (no steps under the wheels).

A route's ``parcels`` (:class:`furrow.sim.route.Parcel`) lay classes out in 2-D over that:
each parcel's signed distance to its polygon (positive inside) plus a smooth random warp
(:data:`PARCEL_WARP_STD_M`, shared by all parcels, so two parcels with a common edge meet
without a gap) is rasterised once at :data:`SD_CELL_M` over the rasters' area and looked up
bilinearly. A parcel covers a point with the weight smoothstep(sd / width + 1/2) (width
:data:`BLEND_CONTACT_M` for contact and colour, :data:`BLEND_HEIGHT_M` for furrow heights),
composited in order (later on top) over the segments' classes. Inside a parcel, furrows run
along its ``furrow_heading_deg``: their phase is the coordinate across that heading. A route
without parcels takes exactly the code paths of before (bit-identical output).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from furrow.config import VehicleConfig
from furrow.errors import ConfigError
from furrow.sim.catalogue import Catalogue, TerrainClass
from furrow.sim.route import Centreline, Route
from furrow.sim.seeding import stream

__all__ = ["Terrain", "band_variance", "spectral_tile"]

SD_CELL_M = 0.1
"""Cell of the raster of arc length, lateral offset, boundary warp and smooth height (m).
Bilinear on it, the smooth height (wavelengths >= 10 m) is within 0.1 mm of the analytic
surface; arc length and offset are exact along straight stretches."""
MARGIN_M = 30.0
"""Ground rasterised around the route (m); beyond it the rasters clamp (only hazy far field
is seen there)."""
COARSE_CELL_M, COARSE_N = 0.04, 1024  # roughness tile above 16 cm: 40.96 m period
FINE_CELL_M, FINE_N = 0.005, 2048  # roughness tile below 16 cm: 10.24 m period
SPLIT_WAVELENGTH_M = 0.16
BLEND_CONTACT_M = 0.10
BLEND_HEIGHT_M = 1.0
WARP_STD_M = 0.10
PARCEL_WARP_STD_M = 0.2
"""Std of the warp of parcel boundaries (m; the issue's 0.1-0.3 m), correlation ~0.6 m."""
PARCEL_SD_CLAMP_M = 4.0
"""Parcel signed distances are clamped to +-this (m): beyond the widest blend and warp."""
CALIBRATION_SPEED_M_S = 0.5  # the paper's a_z figures are at 0.5 m/s
TYRE_PATCH_M = 0.04  # half-size of the 3 x 3 tyre-envelope grid (13x5-6 tyre contact)


def band_variance(exponent: float, wavelength_min_m: float, wavelength_max_m: float) -> float:
    """Variance (m^2, for G_d(n) = n^-w in m^3) of a 1-D profile between two wavelengths."""
    n1, n2 = 1.0 / wavelength_max_m, 1.0 / wavelength_min_m
    if abs(exponent - 1.0) < 1e-9:
        return math.log(n2 / n1)
    return (n1 ** (1 - exponent) - n2 ** (1 - exponent)) / (exponent - 1)


def spectral_tile(
    rng: np.random.Generator,
    n: int,
    cell_m: float,
    exponent: float,
    wavelength_min_m: float,
    wavelength_max_m: float,
) -> np.ndarray:
    """A periodic (n, n) isotropic random field, zero mean, unit std, float32, whose 1-D
    transects have a PSD ~ n^-exponent between the two wavelengths (2-D PSD ~ |k|^-(w+1)).
    Indexed [ix, iy] (x first)."""
    kx = np.fft.fftfreq(n, cell_m)
    ky = np.fft.rfftfreq(n, cell_m)
    k = np.hypot(kx[:, None], ky[None, :])
    k[0, 0] = 1.0
    amp = k ** (-(exponent + 1.0) / 2.0)
    amp[(k < 1.0 / wavelength_max_m) | (k > 1.0 / wavelength_min_m)] = 0.0
    amp[0, 0] = 0.0
    coef = (rng.standard_normal(k.shape) + 1j * rng.standard_normal(k.shape)) * amp
    field = np.fft.irfft2(coef, s=(n, n))
    std = float(field.std())
    return (field / (std if std > 0 else 1.0)).astype(np.float32)


def bilinear_periodic(tile: np.ndarray, cell_m: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample of a periodic (n, n) float32 tile [ix, iy] (node i at x = i cell_m)
    at world x, y."""
    inv = np.float32(1.0 / cell_m)
    return remap_points(
        tile, np.asarray(x, np.float32) * inv, np.asarray(y, np.float32) * inv, True
    )


_REMAP_COLS = 1024  # OpenCV remap maps are 2-D images with fewer than 32767 columns


def remap_points(
    img: np.ndarray, rows: np.ndarray, cols: np.ndarray, wrap: bool = False
) -> np.ndarray:
    """Bilinear samples of the image ``img`` (H, W[, C], float32, at most 4 channels) at
    fractional (row, column) positions, (N,) or (N, C) float32: OpenCV's remap on the points
    laid out as a 1024-column map; borders clamp (or wrap). Exact bilinear for float images."""
    import cv2

    shape = np.shape(rows)
    h, w = img.shape[:2]
    rows = np.asarray(rows, np.float32).ravel()
    cols = np.asarray(cols, np.float32).ravel()
    # OpenCV saturates coordinates beyond +-32767: bring them into range first
    if wrap:
        rows = rows - np.floor(rows * np.float32(1.0 / h)) * np.float32(h)
        cols = cols - np.floor(cols * np.float32(1.0 / w)) * np.float32(w)
    else:
        rows = np.clip(rows, -1.0, h)
        cols = np.clip(cols, -1.0, w)
    n = rows.size
    if n == 0:
        return np.zeros((*shape, *img.shape[2:]), img.dtype)
    pad = (-n) % _REMAP_COLS
    if pad:
        rows = np.concatenate([rows, np.zeros(pad, np.float32)])
        cols = np.concatenate([cols, np.zeros(pad, np.float32)])
    res = cv2.remap(
        img,
        cols.reshape(-1, _REMAP_COLS),
        rows.reshape(-1, _REMAP_COLS),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE,
    )
    return res.reshape(n + pad, *img.shape[2:])[:n].reshape(*shape, *img.shape[2:])


@dataclass(frozen=True)
class _Raster:
    """A raster over the route area, indexed [ix, iy] (x east first), with bilinear
    lookups that clamp at the borders; float32, 1-4 channels."""

    origin_xy_m: tuple[float, float]
    cell_m: float
    data: np.ndarray  # (nx, ny, C) float32

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., C) bilinear values at world points."""
        inv = np.float32(1.0 / self.cell_m)
        u = (np.asarray(x, np.float32) - np.float32(self.origin_xy_m[0])) * inv
        v = (np.asarray(y, np.float32) - np.float32(self.origin_xy_m[1])) * inv
        return remap_points(self.data, u, v)

    @classmethod
    def with_gradient(
        cls, origin: tuple[float, float], cell_m: float, *fields: np.ndarray
    ) -> _Raster:
        """Rasters of ``fields`` each followed by its x and y derivative (central
        differences, per m): channels [f, f_x, f_y, ...]."""
        chans = []
        for f in fields:
            chans += [f, *np.gradient(f, cell_m)]
        return cls(origin, cell_m, np.stack(chans, axis=-1).astype(np.float32))


class Terrain:
    """The ground of one simulated run.

    Args:
        route: the route (segments give the class layout and grades).
        line: its sampled centreline.
        catalogue: the terrain classes.
        vehicle: vehicle parameters (quarter-vehicle model, wheel geometry) for calibration.
        seed: the run's seed (undulation, boundary warp, each class's roughness).
        accel_noise_std_m_s2: the IMU's vertical accelerometer noise, removed from the
            calibration target so that the measured a_z std matches the catalogue.
    """

    def __init__(
        self,
        route: Route,
        line: Centreline,
        catalogue: Catalogue,
        vehicle: VehicleConfig,
        seed: int,
        accel_noise_std_m_s2: float = 0.0,
    ) -> None:
        self.route, self.line, self.catalogue, self.vehicle = route, line, catalogue, vehicle
        self.class_names = catalogue.names
        # class layout along the route: spans of one class, merged across segments
        starts = route.segment_starts_m()
        bounds, span_cls = [], []
        for s0, seg in zip(starts, route.segments, strict=True):
            c = self.class_names.index(_check_class(catalogue, seg.terrain))
            if span_cls and span_cls[-1] == c:
                continue
            if span_cls:
                bounds.append(s0)
            span_cls.append(c)
        self.bounds_m = np.asarray(bounds, float)
        self.span_class = np.asarray(span_cls, np.int64)
        self.parcels = list(route.parcels)
        self.parcel_class = np.array(
            [self.class_names.index(_check_class(catalogue, p.terrain)) for p in self.parcels],
            np.int64,
        )
        self.classes_used = sorted(set(span_cls) | set(self.parcel_class.tolist()))
        self.has_furrows = any(
            catalogue.classes[self.class_names[c]].profile.furrow_amplitude_m > 0
            for c in self.classes_used
        )
        self.has_grade = bool(np.any(line.grade_z_m != 0))
        profiles = [catalogue.classes[name].profile for name in self.class_names]
        self._furrow_amp = np.array([p.furrow_amplitude_m for p in profiles], np.float32)
        self._furrow_k = np.array([2 * np.pi / p.furrow_wavelength_m for p in profiles], np.float32)
        self.seed = int(seed)
        self._undulation(stream(seed, "undulation"))
        self._sd_raster(stream(seed, "warp"))
        if self.parcels:
            self._parcel_raster(stream(seed, "parcel_warp"))
        self._roughness(accel_noise_std_m_s2)

    # ---------------------------------------------------------------- construction
    def _undulation(self, rng: np.random.Generator) -> None:
        und = self.route.undulation
        k = und.waves
        lam = np.exp(rng.uniform(math.log(und.wavelength_min_m), math.log(und.wavelength_max_m), k))
        ang = rng.uniform(0, 2 * np.pi, k)
        wn = 2 * np.pi / lam
        self.und_k = np.column_stack([wn * np.cos(ang), wn * np.sin(ang)])  # rad/m
        # equal slope amplitude per wave: RMS |grad z| = sqrt(sum (A k)^2 / 2) = tan(slope)
        slope_amp = math.sqrt(2.0 / k) * math.tan(math.radians(und.slope_deg))
        self.und_amp = slope_amp / wn
        self.und_phase = rng.uniform(0, 2 * np.pi, k)

    def _sd_raster(self, rng: np.random.Generator) -> None:
        """Rasters over the route area: arc length s, lateral offset d, warped arc length
        s_eff and smooth height z0 (undulation + grades). s and d are the projection on the
        nearest centreline point, found on a 0.4 m grid and bilinearly refined to 0.1 m
        (exact on straight stretches, ~1 mm on a 20 m-radius turn)."""
        from scipy.ndimage import gaussian_filter, map_coordinates
        from scipy.spatial import cKDTree

        line = self.line
        keep = (line.s_m >= -MARGIN_M) & (line.s_m <= line.length_m + MARGIN_M)
        xy = line.xy_m[keep]
        lo = xy.min(axis=0) - MARGIN_M
        hi = xy.max(axis=0) + MARGIN_M
        nx = int(math.ceil((hi[0] - lo[0]) / SD_CELL_M)) + 1
        ny = int(math.ceil((hi[1] - lo[1]) / SD_CELL_M)) + 1
        if max(nx, ny) >= 32000:
            raise ConfigError(
                f"route {self.route.name}: its area ({hi[0] - lo[0]:.0f} x {hi[1] - lo[1]:.0f} m) "
                "exceeds the 3.2 km the terrain rasters cover; split it into shorter routes"
            )
        k = 4  # coarse grid: every 4th cell
        cx = lo[0] + SD_CELL_M * k * np.arange((nx - 1) // k + 2)
        cy = lo[1] + SD_CELL_M * k * np.arange((ny - 1) // k + 2)
        px, py = np.meshgrid(cx, cy, indexing="ij")
        step = 5  # KD-tree on every 5th centreline sample (5 cm), refined by projection
        tree = cKDTree(line.xy_m[::step])
        pts = np.column_stack([px.ravel(), py.ravel()])
        _, idx = tree.query(pts, workers=1)
        i = idx * step
        rel = pts - line.xy_m[i]
        h = line.heading_rad[i]
        along = rel[:, 0] * np.cos(h) + rel[:, 1] * np.sin(h)
        lateral = -rel[:, 0] * np.sin(h) + rel[:, 1] * np.cos(h)
        coarse = np.stack([(line.s_m[i] + along), lateral]).reshape(2, *px.shape)
        fu, fv = np.meshgrid(np.arange(nx) / k, np.arange(ny) / k, indexing="ij")
        s, d = (map_coordinates(c, [fu, fv], order=1, mode="nearest") for c in coarse)
        warp = gaussian_filter(rng.standard_normal((nx, ny)), 0.6 / SD_CELL_M, mode="wrap")
        warp *= WARP_STD_M / max(float(warp.std()), 1e-12)
        gx, gy = np.meshgrid(
            lo[0] + SD_CELL_M * np.arange(nx), lo[1] + SD_CELL_M * np.arange(ny), indexing="ij"
        )
        z0 = self._smooth_height(gx, gy, s)
        origin = (float(lo[0]), float(lo[1]))
        self.s_raster = _Raster.with_gradient(origin, SD_CELL_M, s)  # [s, s_x, s_y]
        self.s_eff = _Raster(origin, SD_CELL_M, (s + warp)[..., None].astype(np.float32))
        # what the renderer needs in one lookup: [z0, z0_x, z0_y, d], and d's gradient
        zg = _Raster.with_gradient(origin, SD_CELL_M, z0, d)
        self.geo = _Raster(origin, SD_CELL_M, np.ascontiguousarray(zg.data[..., :4]))
        self.d_grad = _Raster(origin, SD_CELL_M, np.ascontiguousarray(zg.data[..., 4:]))
        self.extent_xy_m = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def _parcel_raster(self, rng: np.random.Generator) -> None:
        """Each parcel's warped signed distance (m, positive inside, clamped to
        +-:data:`PARCEL_SD_CLAMP_M`) on the 0.1 m grid of the other rasters, four parcels per
        raster; and each parcel's furrow direction."""
        from scipy.ndimage import gaussian_filter

        origin = self.s_raster.origin_xy_m
        nx, ny = self.s_raster.data.shape[:2]
        gx = origin[0] + SD_CELL_M * np.arange(nx)
        gy = origin[1] + SD_CELL_M * np.arange(ny)
        warp = gaussian_filter(rng.standard_normal((nx, ny)), 0.6 / SD_CELL_M, mode="wrap")
        warp *= PARCEL_WARP_STD_M / max(float(warp.std()), 1e-12)
        sds = []
        heading = []
        for p in self.parcels:
            prof = self.catalogue.classes[p.terrain].profile
            if prof.furrow_amplitude_m > 0 and p.furrow_heading_deg is None:
                raise ConfigError(
                    f"route {self.route.name}: parcel {p.name or p.terrain} of {p.terrain} "
                    "has furrows: give its furrow_heading_deg (the direction they run)"
                )
            heading.append(math.radians(p.furrow_heading_deg or 0.0))
            sd = _polygon_signed_distance(np.asarray(p.polygon_xy_m, float), gx, gy)
            sds.append(np.clip(sd + warp, -PARCEL_SD_CLAMP_M, PARCEL_SD_CLAMP_M))
        self._parcel_sd_rasters = [
            _Raster(origin, SD_CELL_M, np.stack(sds[i : i + 4], axis=-1).astype(np.float32))
            for i in range(0, len(sds), 4)
        ]
        h = np.asarray(heading)
        # furrow coordinate across the heading: q = -x sin h + y cos h
        self._parcel_across = np.column_stack([-np.sin(h), np.cos(h)]).astype(np.float32)
        self._furrow_weight_raster(gx, gy)

    def _furrow_weight_raster(self, gx: np.ndarray, gy: np.ndarray) -> None:
        """The share of each furrowed layer in the furrow heights (blend over
        :data:`BLEND_HEIGHT_M`) on the 0.1 m grid, so that a height lookup is one bilinear
        sample and a cosine per furrowed layer (the blend is smooth over 1 m: bilinear within
        1e-2 of it). Layers: each furrowed class of the segments (furrows along the route)
        and each furrowed parcel (along its heading)."""
        self._furrow_layers: list[tuple[int, int]] = []  # (class, layout: -1 route, i parcel)
        if not self.has_furrows:
            return
        chans = []
        for i0 in range(0, gx.size, 256):  # in strips: bounded memory
            X, Y = np.meshgrid(gx[i0 : i0 + 256], gy, indexing="ij")
            wts, cls, lay = self._components(X, Y, BLEND_HEIGHT_M)
            per: dict[tuple[int, int], np.ndarray] = {}
            for wk, ck, lk in zip(wts, cls, lay, strict=True):
                if lk < 0:
                    for c in np.unique(ck):
                        if self._furrow_amp[c] > 0:
                            key = (int(c), -1)
                            per[key] = per.get(key, 0.0) + np.where(ck == c, wk, 0.0)
                elif self._furrow_amp[ck] > 0:
                    per[(int(ck), lk)] = wk
            chans.append(per)
        keys = sorted({k for per in chans for k in per})
        self._furrow_layers = keys
        data = np.zeros((gx.size, gy.size, max(len(keys), 1)), np.float32)
        for j, per in enumerate(chans):
            for m, key in enumerate(keys):
                if key in per:
                    data[j * 256 : (j + 1) * 256, :, m] = per[key]
        origin = self.s_raster.origin_xy_m
        self._furrow_w = [
            _Raster(origin, SD_CELL_M, np.ascontiguousarray(data[..., i : i + 4]))
            for i in range(0, data.shape[-1], 4)
        ]

    def parcel_sd_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(P, ...) warped signed distance (m, positive inside) of each parcel at world
        points (bilinear on the 0.1 m raster)."""
        out = [r.sample(x, y) for r in self._parcel_sd_rasters]
        return np.moveaxis(np.concatenate(out, axis=-1), -1, 0)

    def _components(
        self, x: np.ndarray, y: np.ndarray, width_m: float
    ) -> tuple[list[np.ndarray], list[np.ndarray | int], list[int]]:
        """The layers that make up the ground at world points, each with its weight (they
        sum to 1), class and furrow layout: the segments' two blended classes (layout -1:
        along the route) under the parcels (layout i: parcel i's heading), parcels
        composited in order (later on top) with coverage smoothstep(sd / width + 1/2)."""
        ca, cb, w = self.class_blend(self.s_eff_at(x, y), width_m)
        sd = self.parcel_sd_at(x, y)
        rest = np.ones(np.shape(w), np.float32)
        weights: list[np.ndarray] = []
        for i in range(len(self.parcels) - 1, -1, -1):
            u = np.clip(sd[i] * np.float32(1.0 / width_m) + np.float32(0.5), 0.0, 1.0)
            a = u * u * (3 - 2 * u)
            weights.append(a * rest)
            rest = rest * (1 - a)
        weights = weights[::-1]
        return (
            [rest * (1 - w), rest * w, *weights],
            [ca, cb, *self.parcel_class.tolist()],
            [-1, -1, *range(len(self.parcels))],
        )

    def _parcel_blend(
        self, x: np.ndarray, y: np.ndarray, width_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`class_blend` with the parcels: the two heaviest classes and the weight of
        the second (a third class, at a corner of three, is left out)."""
        per = self._class_weights(x, y, width_m)
        ca = np.argmax(per, axis=-1)
        wa = np.take_along_axis(per, ca[..., None], -1)[..., 0]
        np.put_along_axis(per, ca[..., None], -1.0, axis=-1)
        cb = np.argmax(per, axis=-1)
        wb = np.take_along_axis(per, cb[..., None], -1)[..., 0]
        w = (wb / np.maximum(wa + wb, 1e-12)).astype(np.float32)
        cb = np.where(w > 0, cb, ca)
        return ca, cb, w

    def layout_blend(
        self, x: np.ndarray, y: np.ndarray, width_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(class_a, class_b, w_b) at world points (each point is (1 - w_b) class_a + w_b
        class_b), blended over ``width_m`` across the nearest boundary: of the route's
        segments (:meth:`class_blend` of the warped arc length) or of the parcels."""
        if not self.parcels:
            return self.class_blend(self.s_eff_at(x, y), width_m)
        return self._parcel_blend(x, y, width_m)

    def _smooth_height(self, x: np.ndarray, y: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Undulation plus the segments' grades (m) at world points with arc lengths s."""
        z = np.zeros(np.shape(x))
        for (kx, ky), a, ph in zip(self.und_k, self.und_amp, self.und_phase, strict=True):
            z += a * np.sin(kx * x + ky * y + ph)
        if self.has_grade:
            z += self.line.grade_at(s)
        return z

    def _roughness(self, noise_std: float) -> None:
        self.rough: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for c in self.classes_used:
            name = self.class_names[c]
            rng = stream(self.seed, "roughness", name)
            prof = self.catalogue.classes[name].profile
            w, lmin, lmax = prof.psd_exponent, prof.wavelength_min_m, prof.wavelength_max_m
            split = min(max(SPLIT_WAVELENGTH_M, lmin), lmax)
            coarse = np.zeros((COARSE_N, COARSE_N), np.float32)
            fine = np.zeros((FINE_N, FINE_N), np.float32)
            if lmax > split:
                coarse = spectral_tile(rng, COARSE_N, COARSE_CELL_M, w, split, lmax)
                coarse *= math.sqrt(band_variance(w, split, lmax))
            if split > lmin:
                fine = spectral_tile(rng, FINE_N, FINE_CELL_M, w, lmin, split)
                fine *= math.sqrt(band_variance(w, lmin, split))
            self.rough[c] = (coarse, fine)
            target = math.sqrt(max(prof.az_std_m_s2**2 - noise_std**2, 0.0))
            got = self._calibration_az_std(c, stream(self.seed, "calibration", name))
            scale = target / got if got > 0 else 0.0
            self.rough[c] = (coarse * np.float32(scale), fine * np.float32(scale))

    def _calibration_az_std(self, c: int, rng: np.random.Generator) -> float:
        """Std of the quarter-vehicle body acceleration on class ``c``'s roughness at 0.5 m/s
        along eight 40-m straight transects in random directions (4 wheels, tyre envelope)."""
        from furrow.sim.vehicle import quarter_vehicle_response

        dt = 0.01
        t = np.arange(0.0, 40.0 / CALIBRATION_SPEED_M_S, dt)
        out = []
        for _ in range(8):
            ang = rng.uniform(0, 2 * np.pi)
            x0, y0 = rng.uniform(0, 40.0, 2)
            xy = np.column_stack(
                [
                    x0 + CALIBRATION_SPEED_M_S * t * np.cos(ang),
                    y0 + CALIBRATION_SPEED_M_S * t * np.sin(ang),
                ]
            )
            heading = np.full(t.size, ang)
            zd = self._wheel_roughness_only(c, xy, heading).mean(axis=1)
            _, _, acc = quarter_vehicle_response(zd, dt, self.vehicle)
            out.append(acc[int(2.0 / dt) :])
        return float(np.concatenate(out).std())

    # ---------------------------------------------------------------- lookups
    def sd_at(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """Arc length s, lateral offset d, warped arc length s_eff (class boundaries) and the
        gradients of s and d, at world points."""
        s = self.s_raster.sample(x, y)
        d = self.geo.sample(x, y)[..., 3]
        gd = self.d_grad.sample(x, y)
        return (
            s[..., 0],
            d,
            self.s_eff_at(x, y),
            (s[..., 1], s[..., 2]),
            (gd[..., 0], gd[..., 1]),
        )

    def s_eff_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Warped arc length (m) at world points: what class boundaries are drawn on."""
        return self.s_eff.sample(x, y)[..., 0]

    def class_blend(self, s_eff: np.ndarray, width_m: float) -> tuple[np.ndarray, ...]:
        """(class_a, class_b, w_b): each point is (1 - w_b) class_a + w_b class_b, blending
        across the nearest class boundary over ``width_m``."""
        s = np.asarray(s_eff)
        if self.bounds_m.size == 0:
            c = np.full(s.shape, self.span_class[0])
            return c, c, np.zeros(s.shape, np.float32)
        if self.bounds_m.size == 1:  # one boundary: the same two classes everywhere
            u = np.clip((s - np.float32(self.bounds_m[0])) * np.float32(1.0 / width_m) + 0.5, 0, 1)
            w = (u * u * (3 - 2 * u)).astype(np.float32)
            ca = np.full(s.shape, self.span_class[0])
            return ca, np.full(s.shape, self.span_class[1]), w
        k = np.searchsorted(self.bounds_m, s)  # span index
        # nearest boundary: k-1 (below) or k (above)
        below = np.clip(k - 1, 0, self.bounds_m.size - 1)
        above = np.clip(k, 0, self.bounds_m.size - 1)
        use_above = np.abs(self.bounds_m[above] - s) < np.abs(s - self.bounds_m[below])
        j = np.where(use_above, above, below)
        u = np.clip((s - self.bounds_m[j]) / width_m + 0.5, 0.0, 1.0)
        w = (u * u * (3 - 2 * u)).astype(np.float32)
        return self.span_class[j], self.span_class[j + 1], w

    def label_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Catalogue index of the terrain class at world points."""
        _, _, s_eff, _, _ = self.sd_at(x, y)
        label = self.span_class[np.searchsorted(self.bounds_m, s_eff)]
        if self.parcels:
            sd = self.parcel_sd_at(x, y)
            for i, c in enumerate(self.parcel_class):
                label = np.where(sd[i] > 0, c, label)
        return label

    def _furrow(
        self, c: np.ndarray, d: np.ndarray, grad_d: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, k = self._furrow_amp[c], self._furrow_k[c]
        ph = k * d
        z = a * np.cos(ph)
        dz_dd = -a * k * np.sin(ph)
        return z, dz_dd * grad_d[0], dz_dd * grad_d[1]

    def geometry(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rendered ground height z (m) and its slopes dz/dx, dz/dy at world points
        (undulation + grades + furrows; float32)."""
        x = np.asarray(x)
        y = np.asarray(y)
        ph = (
            self.und_k[:, 0, None] * x.ravel()[None, :]
            + self.und_k[:, 1, None] * y.ravel()[None, :]
            + self.und_phase[:, None]
        )
        z = (self.und_amp[:, None] * np.sin(ph)).sum(0)
        dcos = self.und_amp[:, None] * np.cos(ph)
        zx = (dcos * self.und_k[:, 0, None]).sum(0)
        zy = (dcos * self.und_k[:, 1, None]).sum(0)
        z, zx, zy = (a.reshape(x.shape).astype(np.float32) for a in (z, zx, zy))
        if self.has_grade or self.has_furrows:
            s, d, s_eff, gs, gd = self.sd_at(x, y)
            if self.has_grade:
                slope = np.gradient(self.line.grade_z_m, self.line.s_m)
                z += self.line.grade_at(s).astype(np.float32)
                g = np.interp(s, self.line.s_m, slope).astype(np.float32)
                zx += g * gs[0]
                zy += g * gs[1]
            if self.has_furrows and self.parcels:
                f = self._parcel_furrows(x, y, d, gd)
                z, zx, zy = z + f[0], zx + f[1], zy + f[2]
            elif self.has_furrows:
                ca, cb, w = self.class_blend(s_eff, BLEND_HEIGHT_M)
                fa = self._furrow(ca, d, gd)
                fb = self._furrow(cb, d, gd)
                z += fa[0] + w * (fb[0] - fa[0])
                zx += fa[1] + w * (fb[1] - fa[1])
                zy += fa[2] + w * (fb[2] - fa[2])
        return z, zx, zy

    def _parcel_furrows(
        self, x: np.ndarray, y: np.ndarray, d: np.ndarray, grad_d: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Furrow height and slopes with parcels: each furrowed layer's furrows (along the
        route at offset d below the parcels, along its heading in a parcel) weighted by the
        layer's share over :data:`BLEND_HEIGHT_M` (from the 0.1 m raster of the shares)."""
        z = np.zeros(np.shape(d), np.float32)
        zx, zy = np.zeros_like(z), np.zeros_like(z)
        if not self._furrow_layers:
            return z, zx, zy
        w = np.concatenate([r.sample(x, y) for r in self._furrow_w], axis=-1)
        xf = np.asarray(x, np.float32)
        yf = np.asarray(y, np.float32)
        for m, (c, lk) in enumerate(self._furrow_layers):
            wk = w[..., m]
            if lk < 0:
                f = self._furrow(c, d, grad_d)
            else:
                ax, ay = self._parcel_across[lk]
                f = self._furrow(c, xf * ax + yf * ay, (ax, ay))
            z += wk * f[0]
            zx += wk * f[1]
            zy += wk * f[2]
        return z, zx, zy

    def render_geometry(
        self, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`geometry` for the renderer (float32): the smooth part from the 0.1 m raster
        (within 0.1 mm of the analytic one), furrows analytic in the lateral offset."""
        g = self.geo.sample(x, y)
        z, zx, zy, d = g[..., 0], g[..., 1], g[..., 2], g[..., 3]
        if not self.has_furrows:
            return z, zx, zy
        gdv = self.d_grad.sample(x, y)
        gd = (gdv[..., 0], gdv[..., 1])
        if self.parcels:
            f = self._parcel_furrows(x, y, d, gd)
            return z + f[0], zx + f[1], zy + f[2]
        if len(self.classes_used) == 1:
            c = self.classes_used[0]
            ph = self._furrow_k[c] * d
            a = self._furrow_amp[c]
            g = -a * self._furrow_k[c] * np.sin(ph)
            return z + a * np.cos(ph), zx + g * gd[0], zy + g * gd[1]
        ca, cb, w = self.class_blend(self.s_eff_at(x, y), BLEND_HEIGHT_M)
        fa = self._furrow(ca, d, gd)
        fb = self._furrow(cb, d, gd)
        return (
            z + fa[0] + w * (fb[0] - fa[0]),
            zx + fa[1] + w * (fb[1] - fa[1]),
            zy + fa[2] + w * (fb[2] - fa[2]),
        )

    def _rough_at(self, c: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        coarse, fine = self.rough[c]
        return bilinear_periodic(coarse, COARSE_CELL_M, x, y) + bilinear_periodic(
            fine, FINE_CELL_M, x, y
        )

    def _tyre_points(
        self, xy_m: np.ndarray, heading_rad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World x, y (N, 4, 9) of the 3 x 3 tyre-envelope grid under each wheel."""
        L, B = self.vehicle.wheelbase_m, self.vehicle.track_m
        wx = np.array([L / 2, -L / 2, L / 2, -L / 2])  # FL, RL, FR, RR
        wy = np.array([B / 2, B / 2, -B / 2, -B / 2])
        o = np.array([-TYRE_PATCH_M, 0.0, TYRE_PATCH_M])
        ox, oy = np.meshgrid(o, o, indexing="ij")
        bx = wx[:, None] + ox.ravel()[None, :]
        by = wy[:, None] + oy.ravel()[None, :]
        ch, sh = np.cos(heading_rad)[:, None, None], np.sin(heading_rad)[:, None, None]
        X = xy_m[:, 0, None, None] + ch * bx - sh * by
        Y = xy_m[:, 1, None, None] + sh * bx + ch * by
        return X, Y

    def _wheel_roughness_only(
        self, c: int, xy_m: np.ndarray, heading_rad: np.ndarray
    ) -> np.ndarray:
        X, Y = self._tyre_points(xy_m, heading_rad)
        return self._rough_at(c, X, Y).mean(axis=-1)

    def wheel_heights(self, xy_m: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
        """(N, 4) ground height under each wheel (FL, RL, FR, RR) for body positions
        ``xy_m`` (N, 2) and headings: geometry plus roughness, averaged over the tyre
        contact (a 3 x 3 grid over 8 x 8 cm, the tyre's envelope of short bumps)."""
        X, Y = self._tyre_points(xy_m, heading_rad)
        z, _, _ = self.geometry(X, Y)
        z = z.astype(np.float64)
        if len(self.classes_used) == 1:
            z += self._rough_at(self.classes_used[0], X, Y)
        elif self.parcels:
            wc = self._class_weights(X, Y, BLEND_HEIGHT_M)
            for c in self.classes_used:
                if np.any(wc[..., c] > 0):
                    z += wc[..., c] * self._rough_at(c, X, Y)
        else:
            _, _, s_eff, _, _ = self.sd_at(X, Y)
            ca, cb, w = self.class_blend(s_eff, BLEND_HEIGHT_M)
            for c in self.classes_used:
                wc = np.where(ca == c, 1.0 - w, 0.0) + np.where(cb == c, w, 0.0)
                if np.any(wc > 0):
                    z += wc * self._rough_at(c, X, Y)
        return z.mean(axis=-1)

    def contact_weights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., n_classes) weight of each catalogue class in the contact at world points
        (blended over 0.1 m across boundaries)."""
        if self.parcels:
            return self._class_weights(x, y, BLEND_CONTACT_M)
        _, _, s_eff, _, _ = self.sd_at(x, y)
        ca, cb, w = self.class_blend(s_eff, BLEND_CONTACT_M)
        out = np.zeros((*np.shape(s_eff), len(self.class_names)))
        np.put_along_axis(out, ca[..., None], (1.0 - w)[..., None], axis=-1)
        add = np.zeros_like(out)
        np.put_along_axis(add, cb[..., None], w[..., None], axis=-1)
        return out + add

    def _class_weights(self, x: np.ndarray, y: np.ndarray, width_m: float) -> np.ndarray:
        """(..., n_classes) float64 share of each class at world points, parcels included."""
        wts, cls, _ = self._components(x, y, width_m)
        out = np.zeros((*np.shape(wts[0]), len(self.class_names)))
        for wk, ck in zip(wts, cls, strict=True):
            if np.ndim(ck) == 0:
                out[..., ck] += wk
            else:
                add = np.zeros_like(out)
                np.put_along_axis(add, np.asarray(ck)[..., None], wk[..., None], axis=-1)
                out += add
        return out

    def label_map(self, cell_m: float = 0.05, margin_m: float = 25.0) -> dict[str, np.ndarray]:
        """The truth raster of the simulated ground within ``margin_m`` of the route's
        bounding box (the ground the camera sees: it looks some 20 m ahead and aside), every
        array indexed [ix, iy] (x east first):

        - ``labels`` (nx, ny) uint8: catalogue index of the class at each cell centre
          (:meth:`label_at`: the parcels on top of the segments' classes);
        - ``height_m`` (nx, ny) float32: the rendered ground height z (m, world ENU) at each
          cell centre (:meth:`geometry`: undulation, grades and furrows, no roughness);
        - ``class_names`` (the labels' names), ``cell_size_m``, ``origin_xy_m`` (world x, y
          of the centre of cell [0, 0]).
        """
        line = self.line
        keep = (line.s_m >= 0) & (line.s_m <= line.length_m)
        lo = line.xy_m[keep].min(axis=0) - margin_m
        hi = line.xy_m[keep].max(axis=0) + margin_m
        gx = np.arange(lo[0], hi[0] + cell_m / 2, cell_m)
        gy = np.arange(lo[1], hi[1] + cell_m / 2, cell_m)
        labels = np.empty((gx.size, gy.size), np.uint8)
        height = np.empty((gx.size, gy.size), np.float32)
        for i0 in range(0, gx.size, 256):  # in strips: bounded memory
            X, Y = np.meshgrid(gx[i0 : i0 + 256], gy, indexing="ij")
            labels[i0 : i0 + 256] = self.label_at(X, Y)
            height[i0 : i0 + 256] = self.geometry(X, Y)[0]
        return {
            "labels": labels,
            "height_m": height,
            "class_names": np.asarray(self.class_names),
            "cell_size_m": np.float64(cell_m),
            "origin_xy_m": np.asarray([gx[0], gy[0]]),
        }

    def terrain_class(self, index: int) -> TerrainClass:
        """The catalogue entry of class ``index``."""
        return self.catalogue.classes[self.class_names[index]]


def _polygon_signed_distance(poly_xy: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """(nx, ny) signed distance (m, positive inside) from the grid gx x gy (indexed [ix, iy])
    to the polygon ``poly_xy`` (K, 2; even-odd inside test, distance to the nearest edge);
    cells farther than :data:`PARCEL_SD_CLAMP_M` outside its bounding box get -that."""
    lo = poly_xy.min(axis=0) - 2 * PARCEL_SD_CLAMP_M
    hi = poly_xy.max(axis=0) + 2 * PARCEL_SD_CLAMP_M
    out = np.full((gx.size, gy.size), -2 * PARCEL_SD_CLAMP_M)
    ix = np.flatnonzero((gx >= lo[0]) & (gx <= hi[0]))
    iy = np.flatnonzero((gy >= lo[1]) & (gy <= hi[1]))
    if ix.size == 0 or iy.size == 0:
        return out
    px, py = np.meshgrid(gx[ix], gy[iy], indexing="ij")
    dist2 = np.full(px.shape, np.inf)
    inside = np.zeros(px.shape, bool)
    nxt = np.roll(poly_xy, -1, axis=0)
    for (x0, y0), (x1, y1) in zip(poly_xy, nxt, strict=True):
        ex, ey = x1 - x0, y1 - y0
        t = np.clip(((px - x0) * ex + (py - y0) * ey) / max(ex * ex + ey * ey, 1e-12), 0.0, 1.0)
        np.minimum(dist2, (px - x0 - t * ex) ** 2 + (py - y0 - t * ey) ** 2, out=dist2)
        if y0 != y1:
            crosses = ((y0 > py) != (y1 > py)) & (px < x0 + (py - y0) * ex / ey)
            inside ^= crosses
    out[np.ix_(ix, iy)] = np.where(inside, 1.0, -1.0) * np.sqrt(dist2)
    return out


def _check_class(catalogue: Catalogue, name: str) -> str:
    catalogue[name]  # raises ConfigError naming the known classes
    return name
