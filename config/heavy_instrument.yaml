# The seed table carrying a 12 kg instrument centred on the plate. The springs follow the
# seed's logarithmic working-point law (section 4.2, Fig. 7): referenced to the bare table's
# load per spring (47.25 N, where k = 6958 N/m), so the heavier load gets stiffer springs.
format: avis-payload/1
payload: heavy_instrument
description: Seed table with a 12 kg instrument (0.30 x 0.25 x 0.20 m box) at the centroid.

geometry:
  L1_m: 0.348
  L2_m: 0.300
  a_m: 0.055

mass:
  mass_kg: 31.274
  # plate J plus the box about its own centre, m (b^2 + h^2) / 12 with h the height
  inertia_xx_kgm2: 0.416
  inertia_yy_kgm2: 0.358

springs:
  law: logarithmic
  stiffness_N_per_m: 6958
  reference_load_N: 47.2533
  slope_N_per_m: 2500

actuators:
  stiffness_N_per_m: 8902
  damping_Ns_per_m: 20
  force_limit_N: 25
  slew_limit_N_per_s: 20000

controllers:
  loop_shaping:
    # tuned by `avis design --tune` (controllers/tuning.py; docs/controllers.md)
    bandwidth_hz: 12.73
    leak_hz: 0.02058
    lead_zero_hz: 17.06
    lead_pole_hz: 64.94
    rolloff_hz: 895.8
    rolloff_damping: 0.356
    tuned_for_rate_hz: 2000
  lqg:
    # weights tuned by controllers/tuning_lqg.py (60 generations, seed 1, weight 0.1 on the
    # 30/100 Hz excess; seeds 0 and 1 both end at +0.106 dB: misses the +0.1 dB peak target,
    # meets the others; docs/controllers.md)
    displacement_scale_m: 0.187
    velocity_scale_m_per_s: 3.16e-6
    force_scale_N: 1.0
    floor_corner_hz: 13.9
    floor_accel_noise_m_per_s2: 2.18e-3
    force_noise_N: 9.74e-5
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
