"""The NaturalPoint TrackIR / SmartNav camera family (USB bulk): protocol module and driver; no firmware."""
