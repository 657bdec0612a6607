"""SEAGR host: perception, culture selection, speech and the link to the greeting robot's firmware."""

__version__ = "0.1.0"
