"""python -m capd: the command line; nothing else lives here."""

from capd.cli import main

raise SystemExit(main())
