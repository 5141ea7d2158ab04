"""failsafe: failsafe_cli package."""
