"""Sweeps: reading a multirun's job directories, the callback that ends one, its summary table."""
