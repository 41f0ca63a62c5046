"""Shipped firmware configuration files (TOML)."""
