"""The Nintendo Wii Remote IR camera family (HID): protocol module and driver; no simulator here."""
