# The seed table with an optics breadboard whose centre of mass sits 30 mm towards springs 1/4
# (+x) and 20 mm towards springs 1/2 (-y): heave and tilts couple through the mass matrix and
# the springs carry unequal static loads, each at its own working point (section 4.2).
format: avis-payload/1
payload: offcentre_optics
description: Seed table with a 6 kg optics breadboard mounted off the centroid.

geometry:
  L1_m: 0.348
  L2_m: 0.300
  a_m: 0.055

mass:
  mass_kg: 25.274
  inertia_xx_kgm2: 0.352
  inertia_yy_kgm2: 0.281
  com_x_m: 0.030
  com_y_m: -0.020

springs:
  law: logarithmic
  stiffness_N_per_m: 6958
  reference_load_N: 47.2533
  slope_N_per_m: 2500

actuators:
  stiffness_N_per_m: 8902
  damping_Ns_per_m: 20

controllers:
  loop_shaping:
    # tuned by `avis design --tune` (controllers/tuning.py; docs/controllers.md)
    bandwidth_hz: 24.19
    leak_hz: 0.02024
    lead_zero_hz: 116.4
    lead_pole_hz: 732.1
    rolloff_hz: 851
    rolloff_damping: 0.964
    tuned_for_rate_hz: 2000
  lqg:
    # weights tuned by controllers/tuning_lqg.py (docs/controllers.md)
    displacement_scale_m: 4.46e-3
    velocity_scale_m_per_s: 3.18e-6
    force_scale_N: 1.0
    floor_corner_hz: 17.7
    floor_accel_noise_m_per_s2: 3.25e-3
    force_noise_N: 3.1e-4
    adapt_weights: false
    tuned_for_rate_hz: 2000
  hinf:                    # H-infinity with the floor model (needs slycot: the robust extra)
    # weights chosen in issue 30 (docs/controllers.md): synthesised on the light member of the
    # uncertainty set (mass x0.3) with its +1.5 ms delay, so every pair of perturbations is stable
    floor_corner_hz: 19.8
    floor_accel_noise_m_per_s2: 3.9e-3
    force_noise_N: 5.0e-3
    sensor_noise_m_per_s2: 3.0e-4
    velocity_scale_m_per_s: 3.2e-6
    design_mass_factor: 0.3
    extra_delay_s: 1.5e-3
    reduced_order: 12
