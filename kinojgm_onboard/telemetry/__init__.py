"""Zenoh telemetry: payload layouts (pure) and publishers."""
