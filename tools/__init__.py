"""Offline work on recordings: identification (FRFs, model updating, rigs, excitation signals,
the checked write-back into a payload file), diagnosis (where simulation and recording differ,
which physics the model leaves out, the fit with it) and plots (every figure and report).
Nothing here runs in the control loop; the runtime never imports it."""
