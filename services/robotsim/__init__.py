"""timesight robotsim service."""
