"""The Patriot's registry entry: the Liberty driver module's ``PATRIOT`` family; nothing else."""

from capd.drivers.liberty.driver import PATRIOT

FAMILY = PATRIOT
