"""Render-farm side of pbf: Slurm submission (`pbf submit`), scene sweeps (`pbf sweep`) and
folder status (`pbf status`). Only shells out to sbatch/scancel and reads output folders; it never
imports the solver or Taichi."""
