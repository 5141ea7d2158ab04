"""failsafe: scenarios package."""
