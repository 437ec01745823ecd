"""Measurements: `pbf bench` (speed against error), `pbf validate-physics` (Martin & Moyce, a
resting tank) and `pbf probe` (water depth over floor points)."""
