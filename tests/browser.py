"""Debian's Chromium for the page tests: where it is, and the flags it needs here (root,
no screen, a closed network: without the background-networking flags it keeps trying
to reach Google's hosts)."""

import shutil

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
NO_CHROMIUM = "Debian's chromium is not installed (.ci/run installs it with apt-get)"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
