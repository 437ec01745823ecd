"""The scene file: its schema (frozen dataclasses, one field per TOML key, units and ranges),
the reading of TOML into it (table.py, parse.py), the shape tables (shapes.py) and the bundled
example scenes (bundled.py). Knows nothing of Taichi."""
