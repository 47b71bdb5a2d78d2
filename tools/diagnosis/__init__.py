"""Diagnosis: where simulation and recording differ, which left-out physics explains it, and the fit with it (../shared/docs/diagnosis-contract.md)."""
