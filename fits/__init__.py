"""Fit definitions (TOML), shipped inside the wheel as `lumo.fits`."""
