"""timesight planner service."""
