# The seed's table after model updating (seed section 5): k = 6958 N/m, ka = 8902 N/m, Da = 20 Ns/m.
format: avis-payload/1
payload: default
description: Seed table (Fig. 1) with no payload, parameters after model updating.

geometry:
  L1_m: 0.348        # spring spacing along x (section 4.1)
  L2_m: 0.300        # spring spacing along y
  a_m: 0.055         # actuator distance from its spring

mass:
  mass_kg: 19.274          # m_sys, section 4.1
  inertia_xx_kgm2: 0.313   # section 4.4
  inertia_yy_kgm2: 0.228   # section 4.4

springs:
  law: constant
  stiffness_N_per_m: 6958  # updated k (section 5)

actuators:
  stiffness_N_per_m: 8902  # updated ka
  damping_Ns_per_m: 20     # updated Da
  force_limit_N: 20
  slew_limit_N_per_s: 20000

sensors:
  range_m_per_s2: 20
  noise_m_per_s2_rms: 1.0e-4
  adc_bits: 24

# controllers: (owned by avis.controllers; defaults apply when absent; docs/controllers.md)
controllers:
  loop_shaping:            # one skyhook loop per actuator/sensor pair (section 6.2.2)
    # tuned by `avis design --tune` (controllers/tuning.py; docs/controllers.md)
    bandwidth_hz: 22.88
    leak_hz: 0.02027
    lead_zero_hz: 86.33
    lead_pole_hz: 848.7
    rolloff_hz: 712.8
    rolloff_damping: 1.18
    tuned_for_rate_hz: 2000
    discretization: tustin # prewarped at the crossover
  observer:                # observer + pole placement (section 6.3.3)
    observer_bandwidth_hz: 12   # observer poles on this circle, damping 0.7 to 0.9
    controller_pole_ratio: 3    # controller poles at one third of the observer's
  lqg:                     # LQR + Kalman filter with the floor motion in its model
    # weights tuned by controllers/tuning_lqg.py (docs/controllers.md); untuned: 1e-2, 1e-3, 4, 1e-4, 1e-4
    displacement_scale_m: 0.55
    velocity_scale_m_per_s: 3.2e-6
    force_scale_N: 1.0
    floor_corner_hz: 19.8
    floor_accel_noise_m_per_s2: 3.89e-3
    force_noise_N: 3.38e-4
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

# runtime / supervisor / simulation: (owned by avis.runtime and drivers.sim; defaults apply)
