"""timesight perception service."""
