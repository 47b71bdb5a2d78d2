# The Silverbox (Wigren and Schoukens, ECC 2013): an electronic analogue of one mass on one
# mount, volts in (force analogue) and volts out (displacement analogue). Normalised units:
# a mass of 1, so stiffness and damping are per unit mass and the input gain carries the
# circuit's force per volt. The nominal values are a designer's round numbers (a resonance
# near 70 Hz, 5 % damping, unit static gain), not fitted to any recording.
format: avis-rig/1
rig: silverbox
kind: single_mount
description: Electronic single-mount rig (Silverbox), normalised units, volts in and out.

single_mount:
  mass_kg: 1.0
  spring_stiffness_N_per_m: 193444.0       # (2 pi 70 Hz)^2 per unit mass
  actuator_damping_Ns_per_m: 44.0          # 2 zeta w with zeta = 0.05
  input_gain_N_per_unit: 193444.0          # unit static gain (volts out per volt in)
  input: force
  output: disp
  fit: [k, Da, gain]

signals:
  input: u1
  output: x1
