"""Polhemus Isotrak II (and the original 3SPACE binary format): protocol module and driver."""
