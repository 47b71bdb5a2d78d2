"""Emulators that play the hardware on the far side of a link for hardware-in-the-loop tests: a shared core (the simulated plant behind a link), the CAN nodes, the serial DAQ board."""
