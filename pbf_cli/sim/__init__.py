"""One simulation: the frame loop around the solver (runner), the stability guard, the
per-frame metrics, the Taichi back end, and the summary `pbf validate` prints."""
