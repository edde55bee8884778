"""timesight mapstore service."""
