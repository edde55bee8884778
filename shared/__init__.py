"""timesight's shared package: wire messages, key expressions, geometry, config and Zenoh plumbing."""

__version__ = "0.1.0"
