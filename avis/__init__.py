"""avis: controller runtime for an active vibration isolation table (see README.md)."""
