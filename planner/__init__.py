"""failsafe: planner package."""
