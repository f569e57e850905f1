# Reference run for calibration (issue 14): hard level concrete (travel reduction ~0, the
# zero condition of ASABE S296), RTK GNSS (the simulator's default GNSS is an RTK fixed
# solution), 0.5 m/s as the paper's runs. Three straight legs of 30 m (a calibration needs
# >= 20 m of straight travel per leg to see r0 to 0.03 %) joined by two U-turns, left then
# right, as a field is driven: each 180 deg turn is spread over 10 m with a raised-cosine
# curvature, a mean radius of 10 / pi = 3.2 m (1.6 m at its tightest: 0.31 rad/s of yaw rate
# at 0.5 m/s), so the wheels' effective track (the skid-steer yaw-rate scale) is observable
# against the gyro in both directions. Near level: 0.3 deg RMS undulation.
name: reference
description: calibration run on concrete, three 30 m straight legs and two U-turns, RTK GNSS
segments:
  - {terrain: concrete, length_m: 30.0}
  - {terrain: concrete, length_m: 10.0, turn_deg: 180.0}
  - {terrain: concrete, length_m: 30.0}
  - {terrain: concrete, length_m: 10.0, turn_deg: -180.0}
  - {terrain: concrete, length_m: 30.0}
speed_m_s: 0.5
undulation: {slope_deg: 0.3}
gnss: true
