"""Headless Debian chromium for the browser tests (never a downloaded browser).

Shared by the test folders (``pythonpath = ["tests"]`` in pyproject.toml): the executable and
the flags that let it render meshcat's WebGL without a GPU (see DESIGN.md), and the colours
of the preview's learned path in a screenshot.
"""

from __future__ import annotations

import io

import numpy as np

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


def screenshot_pixels(png: bytes) -> np.ndarray:
    """A screenshot's RGB pixels, shape (height, width, 3), meshcat's "Open Controls" bar
    painted white."""
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    pixels[:40, :] = 255
    return pixels


def path_red(pixels: np.ndarray) -> np.ndarray:
    """Where the learned path's red tube shows, shape (height, width)."""
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return (r > 150) & (g < 90) & (b < 90)


def process_magenta(pixels: np.ndarray) -> np.ndarray:
    """Where the process-on sleeve's magenta shows, shape (height, width)."""
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return (r > 110) & (b > 110) & (g < 80)
