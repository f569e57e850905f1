# furrow terrain catalogue (the simulator's default; see furrow/sim/catalogue.py for the schema).
#
# Anchors from the paper (Reina, Milella, Galati; Sect. 5.2.2-5.2.3, straight runs at 0.5 m/s,
# level ground, zero draught):
#   mean slip        dirt road 0.21 %, unploughed 0.29 %, gravel 0.41 %, ploughed 0.57 %
#   std of a_z       dirt road 0.026, unploughed 0.053, gravel 0.063, ploughed 0.084 m/s^2
#   appearance       ploughed homogeneous dark brown with furrows and ridges; dirt road light
#                    brown with small rock fragments; unploughed light brown with white/grey
#                    spots of dry leaves; gravel white/grey pebbles (Sect. 6.1).
# Every other value is reasoned in the comment beside it.
#
# Shared reasoning:
# - slip.std: the paper gives means only; soil strength varies by tens of percent within a
#   field, and travel reduction follows it, so std = 40 % of the mean. corr_length_m 1.5 m:
#   about two 0.7 m patches, the scale at which the paper's per-patch slip still varies.
# - slip is the travel reduction (ASABE S296) against the zero-condition radius r0 (the
#   rolling radius on hard level ground, no drawbar pull: concrete), not the paper's Eq. 22
#   against the undeformed radius; the paper's means are taken as travel-reduction means.
# - sinkage_m: static sinkage of a wheel under W/4 = 78 N. The 13x5-6 tyre's ground pressure
#   is about 13 kPa (78 N on some 10 x 6 cm); Bekker's z = (p / (k_c / b + k_phi))^(1/n) with
#   Wong's soil values (Theory of Ground Vehicles, Table 2.3) gives 1 mm and less on firm
#   sandy loam and clay, about 1 cm on loose loam. It raises the effective rolling radius a
#   little (the soil takes part of the tyre's deflection; SimSettings.sinkage_radius_ratio).
# - slip is the zero-draught value; the simulator adds the draught term
#   (grade + inertia) / C with the class's slip stiffness C = motion_resistance.mean / slip.mean.
# - motion_resistance (f_r, Eq. 12): rolling-resistance coefficients of tyres on soils
#   (Wong, Theory of Ground Vehicles, Table 1.2: medium-hard soil 0.04-0.08, sand and
#   soft soil 0.15-0.30), ordered like the paper's slip. std = 10 % of the mean (within-field
#   variation of soil strength, damped by the tyre), corr_length_m 2.0 m.
# - track_factor: the skid-steer effective track B_eff / B (Mandow et al. 2007: the sides'
#   instantaneous centres of rotation lie outside the wheels, B_eff 1.3-2x B). The tyres
#   must skid sideways to turn; the more lateral grip against longitudinal traction, the
#   farther out the ICRs (a tracked vehicle's factor is larger on concrete than on snow).
#   Concrete 1.9 is Clearpath's Husky value (husky_control control.yaml,
#   wheel_separation_multiplier 1.875, tuned on hard floors); firm soil and grass a little
#   less (dirt road 1.8, unploughed 1.7); loose ground lets the tyres slide laterally (gravel
#   1.6, ploughed 1.5, soft ploughed 1.4). Reasoned values, not measurements of these soils.
# - profile.psd_exponent 2: ISO 8608 displacement PSD G_d(n) = G_d(n0) (n/n0)^-2 over
#   wavelengths 2.5 cm - 3 m (shorter is enveloped by the 13x5-6 tyre, longer is undulation,
#   which the route sets). The level of G_d is calibrated so that the quarter-vehicle body
#   acceleration (k_w, c_w, m_b of the paper) at 0.5 m/s matches az_std_m_s2 (IMU noise
#   included); it comes out at sub-millimetre to 2 mm height std, below stereo resolution.
# - appearance: sRGB 0-255; base_rgb chosen to read as the paper's colour words; dirt road and
#   unploughed are both light brown a few DN apart (the paper's main colour confusion),
#   ploughed darker and redder (its c1c2c3 clearly apart), gravel near-neutral grey.
#   moisture_fraction, residue_fraction (the share of the ground under wet and under straw
#   patches) and element_cover (the share that keeps the scattered elements) are drawn when
#   the route's settings have soil_patches / element_patches on (issue 16).

classes:
  ploughed:
    description: farmland broken and turned over by a plough; furrows and ridges (vineyard)
    slip: {mean: 0.0057, std: 0.0023, corr_length_m: 1.5}
    motion_resistance: {mean: 0.15, std: 0.015, corr_length_m: 2.0}  # tilled soil, Wong 0.1-0.2
    sinkage_m: 0.010  # loose tilled loam: about 1 cm
    track_factor: 1.5
    profile:
      az_std_m_s2: 0.084
      psd_exponent: 2.0
      # Vineyard inter-row cultivation: tines or discs 0.4-0.5 m apart leave ridges 5-10 cm
      # high; 4 cm amplitude (8 cm crest to trough) every 0.45 m, parallel to the rows.
      furrow_amplitude_m: 0.04
      furrow_wavelength_m: 0.45
    appearance:
      base_rgb: [92, 66, 48]        # homogeneous dark brown
      variation: 0.07
      hue_variation: 0.02
      grain: 0.12
      # issue 16, reasoned shares (no measurement):
      # ploughed: turned soil holds water in the furrows; some stubble turned in
      moisture_fraction: 0.25
      residue_fraction: 0.1
      elements:
        # soil clods 3-6 cm across, slightly darker, cracks between them
        - {kind: clods, rgb: [82, 58, 43], rgb_jitter: 8, cell_m: 0.05, fill: 1.0,
           radius_m: [0.015, 0.03], relief: 0.6}

  unploughed:
    description: unbroken, compact and relatively hard agricultural land (olive grove)
    slip: {mean: 0.0029, std: 0.0012, corr_length_m: 1.5}
    motion_resistance: {mean: 0.07, std: 0.007, corr_length_m: 2.0}  # firm soil, Wong 0.04-0.08
    sinkage_m: 0.002  # firm untilled soil
    track_factor: 1.7
    profile: {az_std_m_s2: 0.053, psd_exponent: 2.0}
    appearance:
      base_rgb: [168, 138, 104]     # light brown, a few DN from dirt road
      variation: 0.09
      hue_variation: 0.02
      grain: 0.10
      # issue 16, reasoned shares (no measurement):
      # unploughed: dry, stubble and straw left on it; leaves in clusters
      moisture_fraction: 0.1
      residue_fraction: 0.3
      element_cover: 0.5
      elements:
        # desiccated leaves (olive leaves are 4-8 cm long, 1-1.5 cm wide): white/grey spots
        - {kind: spots, rgb: [206, 202, 192], rgb_jitter: 14, cell_m: 0.09, fill: 0.30,
           radius_m: [0.008, 0.02], elongation: 2.5, relief: 0.1}
        # dry grass stubble: small, darker, elongated
        - {kind: spots, rgb: [138, 118, 82], rgb_jitter: 10, cell_m: 0.05, fill: 0.2,
           radius_m: [0.003, 0.007], elongation: 3.0, relief: 0.0}

  dirt_road:
    description: unpaved road of well-packed, compacted soil
    slip: {mean: 0.0021, std: 0.0008, corr_length_m: 1.5}
    motion_resistance: {mean: 0.05, std: 0.005, corr_length_m: 2.0}  # packed soil, low end
    sinkage_m: 0.001  # well-packed soil
    track_factor: 1.8
    profile: {az_std_m_s2: 0.026, psd_exponent: 2.0}
    appearance:
      base_rgb: [176, 146, 112]     # light brown
      variation: 0.08
      hue_variation: 0.02
      grain: 0.10
      # issue 16, reasoned shares (no measurement):
      # dirt road: puddle marks in the wheel ruts; pebbles in patches
      moisture_fraction: 0.15
      residue_fraction: 0.1
      element_cover: 0.6
      elements:
        # small rock fragments 1-2.5 cm, grey-beige (the paper: similarities with gravel)
        - {kind: stones, rgb: [186, 180, 168], rgb_jitter: 20, cell_m: 0.07, fill: 0.35,
           radius_m: [0.006, 0.016], elongation: 1.4, relief: 0.5}

  gravel:
    description: unconsolidated mixture of white/grey rock fragments or pebbles
    slip: {mean: 0.0041, std: 0.0016, corr_length_m: 1.5}
    # loose gravel sits between packed and tilled soil for a small tyre (sinkage and
    # bulldozing of the pebbles), and the paper's slip places it there too
    motion_resistance: {mean: 0.09, std: 0.009, corr_length_m: 2.0}
    sinkage_m: 0.004  # pebbles displaced under the tyre
    track_factor: 1.6
    profile: {az_std_m_s2: 0.063, psd_exponent: 2.0}
    appearance:
      base_rgb: [118, 112, 104]     # shadowed gaps between pebbles
      variation: 0.05
      hue_variation: 0.015
      grain: 0.06
      # issue 16, reasoned shares (no measurement):
      # gravel: drains fast; stones nearly everywhere
      moisture_fraction: 0.1
      residue_fraction: 0.05
      element_cover: 0.9
      elements:
        # packed pebbles 1.6-2.8 cm across, white to mid grey
        - {kind: stones, rgb: [198, 196, 190], rgb_jitter: 22, cell_m: 0.028, fill: 1.0,
           radius_m: [0.008, 0.014], elongation: 1.3, relief: 0.8}

  soft_ploughed:
    description: freshly tilled, moist soft soil; high slip (not in the paper)
    # 5-15 % slip is what small 4WD robots see on soft tilled soil; 8 % on the flat, more on
    # a climb through the draught term (C = 0.22 / 0.08 = 2.75: +3 % at a 5 deg climb)
    slip: {mean: 0.08, std: 0.02, corr_length_m: 2.0}
    motion_resistance: {mean: 0.22, std: 0.025, corr_length_m: 2.0}  # soft soil, Wong 0.15-0.3
    sinkage_m: 0.025  # moist freshly tilled soil: Bekker at 13 kPa on soft loam, 2-3 cm
    track_factor: 1.4
    profile:
      # soft soil absorbs short bumps but the ridges are rougher than packed ground: between
      # unploughed and ploughed (a reasoned guess, no measurement)
      az_std_m_s2: 0.07
      psd_exponent: 2.0
      furrow_amplitude_m: 0.03
      furrow_wavelength_m: 0.5
    appearance:
      base_rgb: [74, 54, 41]        # darker, moist brown
      variation: 0.06
      hue_variation: 0.02
      grain: 0.10
      # issue 16, reasoned shares (no measurement):
      # soft ploughed: moist soil
      moisture_fraction: 0.35
      residue_fraction: 0.05
      elements:
        - {kind: clods, rgb: [66, 48, 37], rgb_jitter: 8, cell_m: 0.06, fill: 1.0,
           radius_m: [0.02, 0.035], relief: 0.4}

  concrete:
    description: hard level concrete slab; the zero condition of ASABE S296 (calibration runs)
    # the zero condition itself: ASABE S296 defines r0 as the travel per radian on a hard
    # surface with no drawbar pull, so the travel reduction here is 0 by definition (the
    # tyre's own creep is inside r0); a small spread of 0.01 % along the slab. With a mean of
    # 0 the class has no slip stiffness (the draught of grade and inertia moves no slip)
    slip: {mean: 0.0, std: 0.0001, corr_length_m: 1.5}
    # tyre hysteresis alone: Wong, Theory of Ground Vehicles, Table 1.1 (coefficient of rolling
    # resistance): car tyres on concrete 0.013, tractor tyres on concrete 0.02; 0.015 for the
    # small knobbed 13x5-6 tyre, std 5 % (one slab, little variation)
    motion_resistance: {mean: 0.015, std: 0.00075, corr_length_m: 2.0}
    sinkage_m: 0.0  # no sinkage
    track_factor: 1.9
    profile:
      # a floated slab is smoother than the packed dirt road (ISO 8608 class A): about half its
      # body-acceleration std (a reasoned guess; the IMU's own noise is 0.0055 m/s^2)
      az_std_m_s2: 0.012
      psd_exponent: 2.0
    appearance:
      base_rgb: [166, 165, 160]     # light grey
      variation: 0.05
      hue_variation: 0.01
      grain: 0.12                   # fine texture of the float finish
      # issue 16, reasoned shares (no measurement):
      # concrete: a few damp stains
      moisture_fraction: 0.05
      residue_fraction: 0.02
      elements:
        # fine aggregate and pores showing through: small darker and lighter specks
        - {kind: spots, rgb: [128, 126, 122], rgb_jitter: 10, cell_m: 0.02, fill: 0.35,
           radius_m: [0.002, 0.004], elongation: 1.2, relief: 0.0}
        - {kind: spots, rgb: [196, 195, 190], rgb_jitter: 8, cell_m: 0.03, fill: 0.25,
           radius_m: [0.002, 0.005], elongation: 1.3, relief: 0.0}
