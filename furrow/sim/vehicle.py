"""The simulated vehicle: body motion over the terrain, wheel loads, drive torques, slip.

Body frame REP-103 (x forward, y left, z up), origin on the ground plane under the vehicle
centre; Euler angles as in the paper's Eq. 14 (R = Rz(yaw) Ry(pitch) Rx(roll)): positive
pitch is nose down, positive roll is right side down. Wheel order FL, RL, FR, RR.

- Each wheel corner is a quarter vehicle (paper Eq. 23; k_w, c_w, m_b) driven by the ground
  height under the tyre; the body heave is the mean of the corners, pitch and roll follow
  from the front/rear and left/right corner heights.
- Loads: the quasi-static Eqs. 18-21 generalised to the apparent weight m (g - a) in the body
  frame, so that accelerations transfer load exactly as the tilt does (the four loads balance
  the force and the pitch and roll moments about the centre of gravity).
- Drive torque per wheel: T_i = r (f_r,i F_z,i + m f_x / 4 +- dX_turn), i.e. Eq. 12 plus the
  grade and inertial force shared equally by the four wheels (the paper's quasi-static
  hypothesis), plus the skid-steer turning differential. Motor current I = T / (tau k_t)
  (Eq. 13) is made by :mod:`furrow.sim.sensors`.
- Travel reduction: TR = S_0 + D / C, with S_0 the class's zero-draught travel reduction
  (the paper's means), D the draught per unit load (m f_x / sum F_z: grade and inertia) and
  C = f_r / S_0 the class's slip stiffness. Wheel rates follow
  omega_i = V_side,i / ((1 - TR - e_i) r_eff,i) with each wheel's effective rolling radius
  (:class:`RollingRadius`, issue 14): r0 per side (the zero-condition radius: static load,
  hard level ground), varying with the wheel's load and its sinkage; e_i = ratio z_i / r0
  is the rise of the radius that the class's sinkage z_i gives at the static load, which
  the soil's shear makes up for, so that the truth's travel reduction keeps the class's
  mean and only the sinkage's variation with load shows. With the effect off r_eff = r,
  the undeformed radius, e_i = 0, and everything is Eq. 22 as before. V_side,i = V -+ yaw
  rate chi B / 2 is the skid-steer ICR model (Mandow et al. 2007; chi the class's
  ``track_factor``, 1 with the model off: the geometric track).
- Truth (:func:`slip_truth`): ``travel_reduction`` = 1 - V / (mean_i omega_i r0_side(i))
  (ASABE S296) and ``slip_eq22`` = 1 - V / (mean_i omega_i r) (the paper's Eq. 22).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from furrow.config import VehicleConfig
from furrow.sim.route import Centreline, SpeedProfile
from furrow.sim.seeding import stream

__all__ = [
    "GRAVITY_M_S2",
    "RollingRadius",
    "VehicleMotion",
    "drive",
    "drive_torques",
    "ou_along",
    "quarter_vehicle_response",
    "side_slip_truth",
    "slip_truth",
    "wheel_loads_apparent",
]

GRAVITY_M_S2 = 9.80665
WHEEL_X_SIGN = np.array([1.0, -1.0, 1.0, -1.0])  # front +, rear -  (FL, RL, FR, RR)
WHEEL_Y_SIGN = np.array([1.0, 1.0, -1.0, -1.0])  # left +, right -


def quarter_vehicle_response(
    z_d_m: np.ndarray, dt_s: float, vehicle: VehicleConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body height z_b (m), rate (m/s) and acceleration (m/s^2) of the paper's quarter
    vehicle (Eq. 23) for the ground profile ``z_d_m`` sampled every ``dt_s`` (axis 0; (N,)
    or (N, K) for K corners), starting at rest on the first profile height.

    The same exact first-order-hold discretisation (inputs z_d and its rate) as
    :func:`furrow.estimation.quarter_vehicle.simulate_body_acceleration`, run as linear
    filters on the deviation z_d - z_d[0] from rest (an equilibrium, so the FOH state shift
    vanishes and the start is transient-free).
    """
    k, c, m = vehicle.qv_stiffness_n_m, vehicle.qv_damping_n_s_m, vehicle.qv_sprung_mass_kg
    num, den = _qv_filters(k, c, m, dt_s)
    z_d = np.asarray(z_d_m, float)
    dev = z_d - z_d[:1]
    inputs = (dev, np.gradient(dev, dt_s, axis=0))
    out = []
    for i in range(3):
        y = sum(_lfilter(num[j][i], den, inputs[j]) for j in range(2))
        out.append(y)
    return out[0] + z_d[:1], out[1], out[2]


def _lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    from scipy.signal import lfilter

    return lfilter(b, a, x, axis=0)


_QV_CACHE: dict[tuple[float, float, float, float], tuple[list, np.ndarray]] = {}


def _qv_filters(k: float, c: float, m: float, dt: float) -> tuple[list, np.ndarray]:
    """Transfer functions input j (z_d, z_d') -> output i (z_b, z_b', z_b'') of the FOH
    discretisation of Eq. 23 (as scipy.signal.cont2discrete(method='foh'))."""
    key = (k, c, m, dt)
    if key not in _QV_CACHE:
        from scipy.signal import cont2discrete, ss2tf

        A = np.array([[0.0, 1.0], [-k / m, -c / m]])
        B = np.array([[0.0, 0.0], [k / m, c / m]])
        C = np.array([[1.0, 0.0], [0.0, 1.0], [-k / m, -c / m]])
        D = np.array([[0.0, 0.0], [0.0, 0.0], [k / m, c / m]])
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), dt, method="foh")
        num = []
        den = None
        for j in range(2):
            nj, den = ss2tf(Ad, Bd, Cd, Dd, input=j)
            num.append([nj[i] for i in range(3)])
        _QV_CACHE[key] = (num, den)
    return _QV_CACHE[key]


def wheel_loads_apparent(force_body_n: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """Wheel vertical loads F_z,1..4 (N; FL, RL, FR, RR) carrying the apparent weight
    ``force_body_n`` = m (g - a) in the body frame (N, shape (..., 3)).

    With a = 0 it is the weight F^V of Eq. 17 and the loads are the paper's Eqs. 18-21 (with
    the equilibrium-consistent Eq. 21); with an acceleration the longitudinal and lateral
    d'Alembert forces transfer load through the same lever arms h / L and h / B.
    """
    F = np.asarray(force_body_n, float)
    h, L, B = vehicle.cog_height_m, vehicle.wheelbase_m, vehicle.track_m
    base = -F[..., 2, None] / 4.0
    pitch = F[..., 0, None] * h / (2 * L) * WHEEL_X_SIGN
    roll = F[..., 1, None] * h / (2 * B) * WHEEL_Y_SIGN
    return base + pitch + roll


def drive_torques(
    loads_n: np.ndarray,
    f_r: np.ndarray,
    traction_n: np.ndarray,
    speed_m_s: np.ndarray,
    yaw_rate_rad_s: np.ndarray,
    vehicle: VehicleConfig,
    lateral_mu: float,
) -> np.ndarray:
    """(N, 4) drive torque per wheel (N m).

    T_i = r (f_r,i F_z,i s(V) + X / 4 + y_sign_i dX), with s(V) = tanh(V / 2 cm/s) (no rolling
    resistance at rest), X = m f_x the net traction of the body (grade + inertia), and the
    skid-steer turning differential dX = M_r / (2 B) of the yaw resistance
    M_r = mu_lat (L / 2) sum F_z tanh(alpha / 0.1 rad), alpha the tyres' lateral slip angle
    atan((L/2) |yaw rate| / (V + 5 cm/s)): lateral tyre force grows with slip angle and
    saturates at mu_lat F_z.
    """
    r, L, B = vehicle.wheel_radius_m, vehicle.wheelbase_m, vehicle.track_m
    v = np.asarray(speed_m_s, float)
    rolling = f_r * loads_n * np.tanh(v / 0.02)[:, None]
    alpha = np.arctan2(L / 2 * np.abs(yaw_rate_rad_s), np.abs(v) + 0.05)
    m_r = lateral_mu * (L / 2) * loads_n.sum(axis=1) * np.tanh(alpha / 0.1)
    dx = np.sign(yaw_rate_rad_s) * m_r / (2 * B)
    turn = -WHEEL_Y_SIGN[None, :] * dx[:, None]  # left turn: right wheels push harder
    return r * (rolling + np.asarray(traction_n, float)[:, None] / 4.0 + turn)


@dataclass(frozen=True)
class RollingRadius:
    """Effective rolling radius model of the four tyres (issue 14).

    ``r_undeformed_m`` is the tyre's undeformed radius r (the estimator's
    ``vehicle.wheel_radius_m``); ``r0_left_m`` / ``r0_right_m`` the zero-condition radii per
    side (static load W/4, hard level ground, no drawbar pull); ``drop_frac`` the part of
    r below r0 (before the side difference) that scales with the wheel's load;
    ``sinkage_ratio`` the rise of r_eff per metre of sinkage. :meth:`off` is r everywhere.
    """

    r_undeformed_m: float
    r0_left_m: float
    r0_right_m: float
    drop_frac: float = 0.0
    sinkage_ratio: float = 0.0
    static_load_n: float = 1.0

    @classmethod
    def off(cls, r_m: float, static_load_n: float = 1.0) -> RollingRadius:
        """Every wheel rolls on the undeformed radius ``r_m`` (the model before issue 14)."""
        return cls(r_m, r_m, r_m, static_load_n=static_load_n)

    @classmethod
    def from_fractions(
        cls,
        r_m: float,
        drop_frac: float,
        side_diff_frac: float,
        sinkage_ratio: float,
        static_load_n: float,
    ) -> RollingRadius:
        """r0 = r (1 - drop_frac); r0_left = r0 (1 + side_diff_frac / 2), r0_right = r0
        (1 - side_diff_frac / 2); ``static_load_n`` = W / 4 (N), the load of r0."""
        r0 = r_m * (1.0 - drop_frac)
        return cls(
            r_m,
            r0 * (1.0 + side_diff_frac / 2),
            r0 * (1.0 - side_diff_frac / 2),
            drop_frac,
            sinkage_ratio,
            static_load_n,
        )

    @property
    def is_off(self) -> bool:
        """True when every wheel rolls on the undeformed radius."""
        r = self.r_undeformed_m
        return self.r0_left_m == r and self.r0_right_m == r and self.sinkage_ratio == 0.0

    @property
    def r0_wheel_m(self) -> np.ndarray:
        """(4,) zero-condition radius of each wheel (FL, RL, FR, RR), m."""
        return np.where(WHEEL_Y_SIGN > 0, self.r0_left_m, self.r0_right_m)

    def effective(self, loads_n: np.ndarray, sinkage_m: np.ndarray) -> np.ndarray:
        """(N, 4) effective rolling radius (m) of each wheel under ``loads_n`` (N, 4; N) with
        the static sinkage of its ground ``sinkage_m`` (N, 4; m, at the load W/4):
        r_side (1 - drop F / (W/4)) + sinkage_ratio z (F / (W/4)), r_side = r0_side / (1 - drop)
        (the tyre's deflection and the sinkage both linear in the load)."""
        if self.is_off:
            return np.full(np.shape(loads_n), self.r_undeformed_m)
        rel = np.asarray(loads_n, float) / self.static_load_n
        r_side = self.r0_wheel_m / (1.0 - self.drop_frac)
        return r_side * (1.0 - self.drop_frac * rel) + self.sinkage_ratio * sinkage_m * rel


def side_slip_truth(
    speed_m_s: np.ndarray,
    yaw_rate_rad_s: np.ndarray,
    omega_wheel_rad_s: np.ndarray,
    radius: RollingRadius,
    track_m: float,
    model_slip: np.ndarray,
    min_speed_m_s: float = 0.01,
) -> np.ndarray:
    """(N, 2) travel reduction of the left and right side (fraction): 1 - v_side / (mean of
    the side's omega_i r0_i), v_side = V -+ yaw_rate B / 2 the ground speed of the side's
    contact line (m/s). In a skid-steer turn the inner side comes out negative (its wheels
    turn slower than the ground under them moves) and the outer side above the vehicle's.
    Where a side's wheel speed is below ``min_speed_m_s`` it is the model's ``model_slip``."""
    w = np.asarray(omega_wheel_rad_s, float) * radius.r0_wheel_m
    wheel = np.column_stack([w[:, :2].mean(axis=1), w[:, 2:].mean(axis=1)])
    v = np.asarray(speed_m_s, float)[:, None] + np.outer(
        yaw_rate_rad_s, [-track_m / 2, track_m / 2]
    )
    moving = np.abs(wheel) >= min_speed_m_s
    out = 1.0 - v / np.where(moving, wheel, 1.0)
    return np.where(moving, out, np.asarray(model_slip, float)[:, None])


def slip_truth(
    speed_m_s: np.ndarray,
    omega_wheel_rad_s: np.ndarray,
    model_slip: np.ndarray,
    r_eff_m: np.ndarray,
    radius: RollingRadius,
    min_speed_m_s: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """(travel_reduction, slip_eq22), fractions, per sample.

    travel_reduction = 1 - V / (mean_i omega_i r0_side(i)) (ASABE S296, zero-condition radius)
    and slip_eq22 = 1 - V / (mean_i omega_i r) (paper Eq. 22, undeformed radius), from the
    forward speed ``speed_m_s`` and the wheel rates ``omega_wheel_rad_s`` (N, 4). Where the
    wheels' theoretical speed is below ``min_speed_m_s`` (at rest) both take the model's
    limit with equal side speeds: omega_i = V / ((1 - S) r_eff,i). With the radius model off
    both are ``model_slip`` exactly.
    """
    s = np.asarray(model_slip, float)
    if radius.is_off:
        return s.copy(), s.copy()
    v = np.asarray(speed_m_s, float)
    w = np.asarray(omega_wheel_rad_s, float)
    r0 = radius.r0_wheel_m
    r = radius.r_undeformed_m
    vt_r0 = (w * r0).mean(axis=1)
    vt_r = w.mean(axis=1) * r
    # the limit at rest: V / mean(omega r0) -> (1 - S) / mean(r0 / r_eff)
    lim_tr = 1.0 - (1.0 - s) / (r0 / r_eff_m).mean(axis=1)
    lim_eq = 1.0 - (1.0 - s) / (r / r_eff_m).mean(axis=1)
    moving = np.abs(vt_r) >= min_speed_m_s
    safe_r0 = np.where(moving, vt_r0, 1.0)
    safe_r = np.where(moving, vt_r, 1.0)
    tr = np.where(moving, 1.0 - v / safe_r0, lim_tr)
    eq = np.where(moving, 1.0 - v / safe_r, lim_eq)
    return tr, eq


def ou_along(rng: np.random.Generator, n: int, step: float, corr_length: float) -> np.ndarray:
    """Unit-variance Ornstein-Uhlenbeck samples on a uniform grid of ``n`` steps of ``step``
    (the same length unit as ``corr_length``), started from its stationary law."""
    from scipy.signal import lfilter

    phi = math.exp(-step / corr_length)
    e = rng.standard_normal(n)
    e[1:] *= math.sqrt(1 - phi * phi)
    return lfilter([1.0], [1.0, -phi], e)


@dataclass(frozen=True)
class VehicleMotion:
    """True vehicle state on the base time grid ``t_s`` (uniform, from 0).

    Positions world ENU (m); ``rpy_rad`` (N, 3) Eq. 14 angles; ``speed_m_s`` forward speed V
    along the body x axis; ``accel_world_m_s2`` (N, 3); ``specific_force_m_s2`` (N, 3) in the
    body frame (what an accelerometer at the body origin feels, gravity included);
    ``omega_body_rad_s`` (N, 3); per wheel (N, 4): ``loads_n``, ``f_r``, ``torque_nm``,
    ``omega_wheel_rad_s``, ``r_eff_m`` (effective rolling radius); vehicle ``slip`` (N,), the
    model's travel reduction TR that sets the wheel rates; ``travel_reduction`` and
    ``slip_eq22`` (N,) the truth from the wheel rates (:func:`slip_truth`; equal to ``slip``
    with the radius model off); ``f_r_vehicle`` (load-weighted); ``label`` (N,) catalogue index
    under the body centre; ``s_m`` arc length; ``az_body_m_s2`` the quarter-vehicle body
    acceleration (the mean of the corners); ``radius`` the rolling-radius model;
    ``track_factor`` (N,) the skid-steer chi in effect (1 with the model off); ``side_slip``
    (N, 2) the travel reduction of the left and right side against the ground speed of its
    contact line (:func:`side_slip_truth`).
    """

    t_s: np.ndarray
    s_m: np.ndarray
    position_m: np.ndarray
    rpy_rad: np.ndarray
    R_world_body: np.ndarray
    speed_m_s: np.ndarray
    accel_world_m_s2: np.ndarray
    specific_force_m_s2: np.ndarray
    omega_body_rad_s: np.ndarray
    loads_n: np.ndarray
    f_r: np.ndarray
    f_r_vehicle: np.ndarray
    slip: np.ndarray
    torque_nm: np.ndarray
    omega_wheel_rad_s: np.ndarray
    label: np.ndarray
    az_body_m_s2: np.ndarray
    r_eff_m: np.ndarray
    travel_reduction: np.ndarray
    slip_eq22: np.ndarray
    radius: RollingRadius
    track_factor: np.ndarray
    side_slip: np.ndarray


def rotation_rpy(rpy: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll) (Eq. 14) for (N, 3) roll, pitch, yaw."""
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((rpy.shape[0], 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def drive(
    terrain,  # furrow.sim.terrain.Terrain (not imported: avoids a cycle)
    line: Centreline,
    profile: SpeedProfile,
    vehicle: VehicleConfig,
    seed: int,
    lateral_mu: float = 0.3,
    radius: RollingRadius | None = None,
    skid_steer: bool = False,
) -> VehicleMotion:
    """Drive ``vehicle`` along ``line`` with ``profile`` over ``terrain``: the true motion,
    loads, torques, slip and wheel rates on the profile's time grid. ``seed`` draws each
    class's slip and motion-resistance variation along the path; ``radius`` is the tyres'
    rolling-radius model (default: the undeformed ``vehicle.wheel_radius_m`` everywhere);
    ``skid_steer`` turns the wheels by the ICR model with each class's ``track_factor``
    (default: the geometric track, chi = 1)."""
    if radius is None:
        radius = RollingRadius.off(vehicle.wheel_radius_m)
    t, s, v_h = profile.t_s, profile.s_m, profile.v_m_s
    dt = float(t[1] - t[0])
    n = t.size
    xy, heading, kappa = line.at(s)
    # --- vertical dynamics: a quarter vehicle per corner --------------------------------
    zd = terrain.wheel_heights(xy, heading)  # (N, 4)
    zb, zb_dot, zb_dd = quarter_vehicle_response(zd, dt, vehicle)
    L, B = vehicle.wheelbase_m, vehicle.track_m
    z = zb.mean(axis=1)
    z_dot = zb_dot.mean(axis=1)
    az = zb_dd.mean(axis=1)
    front, rear = zb[:, [0, 2]].mean(1), zb[:, [1, 3]].mean(1)
    left, right = zb[:, [0, 1]].mean(1), zb[:, [2, 3]].mean(1)
    pitch = np.arcsin(np.clip((rear - front) / L, -1, 1))
    roll = np.arcsin(np.clip((left - right) / (B * np.cos(pitch)), -1, 1))
    yaw = np.unwrap(heading)
    rpy = np.column_stack([roll, pitch, yaw])
    R = rotation_rpy(rpy)
    # --- kinematics --------------------------------------------------------------------
    tangent = np.column_stack([np.cos(heading), np.sin(heading)])
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])
    a_h = profile.a_m_s2[:, None] * tangent + (v_h**2 * kappa)[:, None] * normal
    acc = np.column_stack([a_h, az])
    vel = np.column_stack([v_h[:, None] * tangent, z_dot])
    speed = np.einsum("ni,ni->n", vel, R[:, :, 0])  # forward speed along body x
    f_body = np.einsum("nji,nj->ni", R, acc + np.array([0.0, 0.0, GRAVITY_M_S2]))
    rates = np.gradient(rpy, dt, axis=0)
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    omega = np.column_stack(
        [
            rates[:, 0] - rates[:, 2] * sp,
            rates[:, 1] * cr + rates[:, 2] * cp * sr,
            -rates[:, 1] * sr + rates[:, 2] * cp * cr,
        ]
    )
    # --- loads, contact properties, slip ------------------------------------------------
    m = vehicle.mass_kg
    loads = wheel_loads_apparent(-m * f_body, vehicle)
    wx = np.array([L / 2, -L / 2, L / 2, -L / 2])
    wy = np.array([B / 2, B / 2, -B / 2, -B / 2])
    ch, sh = np.cos(heading)[:, None], np.sin(heading)[:, None]
    wxw = xy[:, 0, None] + ch * wx - sh * wy
    wyw = xy[:, 1, None] + sh * wx + ch * wy
    weights = terrain.contact_weights(wxw, wyw)  # (N, 4, C)
    s_wheel, _, _, _, _ = terrain.sd_at(wxw, wyw)
    n_cls = len(terrain.class_names)
    fr_cls = np.zeros((n, 4, n_cls))
    s0_cls = np.zeros((n, 4, n_cls))
    stiff = np.ones(n_cls)
    sink_cls = np.array([terrain.terrain_class(c).sinkage_m for c in range(n_cls)])
    grid_s = line.s_m
    step = float(grid_s[1] - grid_s[0])
    for c in terrain.classes_used:
        tc = terrain.terrain_class(c)
        name = terrain.class_names[c]
        xi_s = ou_along(stream(seed, "slip", name), grid_s.size, step, tc.slip.corr_length_m)
        xi_f = ou_along(
            stream(seed, "motion_resistance", name),
            grid_s.size,
            step,
            tc.motion_resistance.corr_length_m,
        )
        s0_cls[..., c] = tc.slip.mean + tc.slip.std * np.interp(s_wheel, grid_s, xi_s)
        fr_cls[..., c] = tc.motion_resistance.mean + tc.motion_resistance.std * np.interp(
            s_wheel, grid_s, xi_f
        )
        stiff[c] = tc.motion_resistance.mean / max(tc.slip.mean, 1e-6)
    f_r = np.maximum((weights * fr_cls).sum(-1), 0.0)
    s0 = (weights * s0_cls).sum(-1)
    inv_c = (weights / stiff).sum(-1)
    traction = m * f_body[:, 0]
    draught = traction / loads.sum(axis=1)
    slip = np.clip((s0 + draught[:, None] * inv_c).mean(axis=1), -0.5, 0.9)
    torque = drive_torques(loads, f_r, traction, speed, omega[:, 2], vehicle, lateral_mu)
    # skid-steer ICR model: the vehicle's effective track factor chi is the mean of its
    # wheels' classes' (each wheel's contact weights); the wheels' peripheral speeds (before
    # slip) are V -+ omega chi B / 2, their contact lines move at V -+ omega B / 2
    if skid_steer:
        chi_cls = np.array([terrain.terrain_class(c).track_factor for c in range(n_cls)])
        chi = (weights @ chi_cls).mean(axis=1)
    else:
        chi = np.ones(n)
    side = speed[:, None] - (omega[:, 2] * chi)[:, None] * (B / 2) * WHEEL_Y_SIGN[None, :]
    sinkage = weights @ sink_cls  # static sinkage of each wheel's ground (m)
    r_eff = radius.effective(loads, sinkage)
    # the class's travel reduction is against r0: where sinkage raises the radius at the
    # static load, the soil shears that much more (the catalogue's means stay the truth's)
    shear = 1.0 - slip[:, None]
    if not radius.is_off:
        shear = shear - radius.sinkage_ratio * sinkage / radius.r0_wheel_m
    omega_wheel = side / (shear * r_eff)
    travel_reduction, slip_eq22 = slip_truth(speed, omega_wheel, slip, r_eff, radius)
    f_r_vehicle = (f_r * loads).sum(1) / loads.sum(1)
    side_slip = side_slip_truth(speed, omega[:, 2], omega_wheel, radius, B, slip)
    label = terrain.label_at(xy[:, 0], xy[:, 1])
    position = np.column_stack([xy, z])
    return VehicleMotion(
        t_s=t,
        s_m=s,
        position_m=position,
        rpy_rad=rpy,
        R_world_body=R,
        speed_m_s=speed,
        accel_world_m_s2=acc,
        specific_force_m_s2=f_body,
        omega_body_rad_s=omega,
        loads_n=loads,
        f_r=f_r,
        f_r_vehicle=f_r_vehicle,
        slip=slip,
        torque_nm=torque,
        omega_wheel_rad_s=omega_wheel,
        label=label,
        az_body_m_s2=az,
        r_eff_m=r_eff,
        travel_reduction=travel_reduction,
        slip_eq22=slip_eq22,
        radius=radius,
        track_factor=chi,
        side_slip=side_slip,
    )
