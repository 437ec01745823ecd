"""Shapes in space: scene shapes as world solids (signed distances, mesh queries), the fluid
lattice seeded into blocks and shapes, and motion schedules (keyframes, the pusher). NumPy and
trimesh only; imports nothing of the scene package."""
