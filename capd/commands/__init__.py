"""The subcommand modules of the capd command line; cli.py imports those named in COMMANDS."""

COMMANDS: tuple[str, ...] = (
    "run",
    "check",
    "sim",
    "record",
    "replay",
    "takes",
    "convert",
    "fill",
    "angles",
    "devices",
    "discover",
    "calibrate",
    "motion",
    "render",
    "plot",
)
