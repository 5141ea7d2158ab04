"""failsafe: server package."""
