"""Identification: FRF estimation (MIMO H1), model updating by the seed's response function method (section 5), UFF 58 files, the single-mount and actuator rigs, measured transmissibility."""
