"""Headless Debian chromium for the browser tests (never a downloaded browser).

Shared by the test folders (``pythonpath = ["tests"]`` in pyproject.toml): the executable and
the flags that let it render meshcat's WebGL without a GPU (see DESIGN.md).
"""

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=gl-egl",
    "--ignore-gpu-blocklist",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
