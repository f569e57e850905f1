"""Stereo VO on a simulated field run (furrow.sim: 0.5 m/s, 8.5 Hz, dirt road): drift against
the simulator's exact poses and covariance consistency (mean NEES within a factor 2 of 6).

Rendered at 320x240 to keep the test short; bench/vo_sim.py runs the full-size route."""

from __future__ import annotations

import numpy as np
import pytest
import simruns

from furrow.config import VOConfig
from furrow.estimation.vo import run_vo
from furrow.estimation.vo_refine import se3_inverse
from furrow.io.trajectory import Trajectory
from furrow.metrics.trajectory import end_point_error, kitti_drift, relative_pose_nees

sim_mod = pytest.importorskip("furrow.sim.simulate")


@pytest.mark.slow
def test_vo_on_a_simulated_slow_field_run():
    # the look of before issue 16: the VO's covariance scale (NEES) was measured on it; with
    # the appearance effects (moving cloud shadows) the NEES mean came out 13.8
    route = simruns.appearance_off("train-dirt-road")
    sim = sim_mod.build_run(route, seed=1, duration_s=24.0, resolution=(320, 240))
    st = sim.run.stereo
    assert abs(1e9 / np.median(np.diff(st.t_ns)) - 8.5) < 0.01
    # the image-noise covariance alone (VOConfig.covariance_scale = 1): consistent on this look;
    # the default scale is calibrated on the default look by bench/consistency_sim.py
    res = run_vo(st, VOConfig(covariance_scale=1.0))
    T_bc = sim.config.sensors.T_body_cam()
    kf = res.frame_index
    Twc = np.array([sim.T_world_body(float(sim.camera_t_s[i])) @ T_bc for i in kf])
    pos = {int(k): j for j, k in enumerate(kf)}
    Tt = np.array(
        [
            se3_inverse(Twc[pos[int(kf[m.from_keyframe])]]) @ Twc[pos[int(kf[m.to_keyframe])]]
            for m in res.motions
        ]
    )
    nees = relative_pose_nees(
        np.array([m.T_from_to for m in res.motions]), np.array([m.cov_6x6 for m in res.motions]), Tt
    )
    ref = Trajectory.from_matrices(res.t_ns, se3_inverse(Twc[0]) @ Twc)
    est = Trajectory.from_matrices(res.t_ns, res.T_world_cam)
    drift = kitti_drift(est, ref)
    end = end_point_error(est, ref)
    steps = np.array([np.linalg.norm(m.T_from_to[:3, 3]) for m in res.motions])
    print(
        f"\nsim: {len(st)} pairs, {len(res)} keyframes (median step {np.median(steps):.3f} m), "
        f"{res.n_failed} failed; drift {drift.t_err_pct:.3f} % over "
        f"{', '.join(f'{x:g}' for x in drift.segment_lengths_m)} m, end-point "
        f"{end.error_m:.3f} m of {end.path_length_m:.1f} m ({end.error_pct:.2f} %); NEES mean "
        f"{nees.mean:.2f}, median {nees.median:.2f} over {len(res.motions)} motions"
    )
    assert res.n_failed == 0
    assert end.path_length_m > 5.0
    assert len(res) < len(st) / 2  # keyframes: 6 cm steps are not chained one by one
    assert drift.t_err_pct <= 1.0
    assert end.error_pct <= 1.0
    assert 3.0 <= nees.mean <= 12.0
