"""The studio monitor: the page's built assets and the Python side of its views; not the HTTP server.

``capd.control.http`` serves what is here: ``ASSETS`` (the page, its bundle and the licences of the
JavaScript it bundles, built from ``src/`` by ``build.mjs`` out of npm packages; see
``docs/http-api.md``), ``live`` (frames pushed to pages) and ``library`` (takes, motions, the
scratchpad).
"""

from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).resolve().parent / "dist"


def assets_missing_page() -> str:
    """What ``/`` answers when the page was never built (a checkout without ``npm run build``)."""
    return (
        "<!doctype html><meta charset=utf-8><title>capd monitor</title>"
        "<p>The monitor's page is not built in this installation. In a checkout run "
        "<code>npm ci &amp;&amp; npm run build</code> (Node.js and npm), or reinstall capd "
        "with npm on the PATH; the JSON API under <code>/api/</code> works without it.</p>"
    )
