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
    bandwidth_hz: 25.99
    leak_hz: 0.02035
    lead_zero_hz: 121.3
    lead_pole_hz: 785.5
    rolloff_hz: 872.4
    rolloff_damping: 1.09
    tuned_for_rate_hz: 2000
