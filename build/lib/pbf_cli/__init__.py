"""pbf: a batch simulator of liquids by Position Based Fluids (Macklin & Mueller 2013)."""

__version__ = "0.1.0"
