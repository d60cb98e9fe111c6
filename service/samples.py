"""One tracker sample as a row of floats: the layout the recorder checks and the store packs.

``t, x, y, z, qx, qy, qz, qw, quality`` (seconds, metres, quaternion x, y, z, w, the tracker's
quality), NaN for an absent value. :mod:`.tracker_batch` decodes payloads into such rows, the
recorder counts them, and :mod:`.store` writes them as packed float64 blocks and reads them back
(also from the per-sample ``samples`` table, whose columns carry the same names).
"""

from __future__ import annotations

COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "quality")
T, X, Y, Z, QX, QY, QZ, QW, QUALITY = range(len(COLUMNS))
N_COLUMNS = len(COLUMNS)
