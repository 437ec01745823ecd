"""The constants of the constraint projection's accelerations, in one table.

Each is a measured choice, not physics: one line says why it has this value, and
docs/decisions.md keeps the measurement, with the figure and the commit, under the heading
named in brackets ([Second level]: "Second coarse level and local peak passes"). Plain
Python: `pbf validate` reads the rules here without Taichi.
"""

# ---- Chebyshev semi-iterative acceleration (projection.ChebyshevSchedule) ------------------
# Restart above this mean compression: far from rest the acceleration only amplified the
# expansion of an over-packed start [Faster convergence].
CHEBYSHEV_BELOW = 0.05
# ... or when any particle is compressed past this: coincident pairs flew apart
# [Faster convergence].
CHEBYSHEV_PEAK_BELOW = 0.1

# ---- Reused denominators (the lambda passes after a substep's first) ----------------------
# A particle compressed past this gets its denominator recomputed: a stale, too small one
# over-pushed coincident pairs at 2.6x plain Jacobi's speed [Reused denominators].
REFRESH_ABOVE = 0.05

# ---- Coarse correction before the loop (coarse.py) ----------------------------------------
SWEEPS = 30  # Jacobi sweeps of the coarse Poisson equation; 60 stopped a tank settling [CFL "auto"]
# A cell is air (phi = 0) below this fraction of its rest count and AIR_BELOW under-dense: a
# cell cut by a wall holds fewer particles at rest density and must not draw fluid into the
# solid [Coarse correction].
FLUID_FILL = 0.75
AIR_BELOW = 0.02
# Serial sweeps below this many fluid cells: a parallel sweep's dispatch and barrier cost more
# there (16-80 us a launch) [Fewer dispatches].
SERIAL_BELOW_CELLS = 4000
# A cell's compression counts up to this: a pile-up far from rest is the loop's, where a full
# coarse push flung it apart [Coarse correction].
CELL_COMPRESSION_CAP = 0.05
# Fraction of -grad phi applied before the loop: the full move over-corrected; half ran 3 %
# faster at the same error [Coarse correction].
STRENGTH = 0.5

# ---- The second coarse level and the local peak passes (from TWO_LEVEL_FROM particles) ----
# Both run from this many particles: below it their launches cost more than the passes they
# save (1.15x the time at 30,000, 0.87x at 100,000) [Second level].
TWO_LEVEL_FROM = 50_000
# The loop's first correction applies the full -grad phi of what the first pass measured above
# the target; 1.25 and 1.5 were faster but left a resting tank livelier [Second level].
MEASURED_STRENGTH = 1.0
# A local pass moves the particles past the peak bound and this many rings of neighbours:
# without a ring the peak stalled, two cost twice as much for nothing [Second level].
LOCAL_RINGS = 1
# A local pass that takes less than this off the peak hands over to a full pass: a cluster
# held by still particles settles with its peak above the bound [Second level].
LOCAL_MIN_GAIN = 0.02

# ---- solver.cfl = "auto" --------------------------------------------------------------------
# CFL 2 where the second level runs (0.79-0.82 of CFL 1's time on the headline second, the same
# compression), 1 elsewhere (CFL 2 cost more at 8,000 particles) [CFL "auto"].
AUTO_CFL_LARGE = 2.0
AUTO_CFL = 1.0
