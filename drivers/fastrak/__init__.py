"""Polhemus FASTRAK (and InterSense Fastrak-compatible units): protocol module and driver."""
