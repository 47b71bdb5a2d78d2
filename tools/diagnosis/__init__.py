"""Diagnosis: where simulation and recording differ, which left-out physics explains it, and the fit with it (docs/reference/diagnosis-contract.md)."""
