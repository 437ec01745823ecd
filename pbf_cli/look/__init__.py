"""Looking at a run: frame previews, run plots and surface meshes (optional extras)."""
