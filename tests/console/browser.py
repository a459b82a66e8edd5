"""Test-only code (issue 28): the system's Chromium for the console's browser tests and
benchmark (Playwright drives it; no browser is ever downloaded)."""

from __future__ import annotations

import shutil

#: headless, as root in a container, on a closed network (no background connections: on
#: such a machine Chromium's own requests are refused, many at a time)
CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
)

#: how to get it, for a skip or an error message
INSTALL = "apt-get install -y chromium (Debian's package; Playwright uses the system browser)"


def chromium_path() -> str | None:
    """The system's Chromium, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")
