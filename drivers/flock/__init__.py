"""Ascension Flock of Birds (standalone and on the Fast Bird Bus): protocol module and driver."""
