"""capd: a daemon that bridges live motion-capture hardware to OSC, VMC and recorded takes."""

__version__ = "0.1.0"
