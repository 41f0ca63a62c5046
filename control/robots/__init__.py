"""Shipped robot parameter files (TOML, one [robot] table each)."""
