"""Polhemus Liberty, Patriot and Latus (serial and USB): one protocol module and the driver."""
