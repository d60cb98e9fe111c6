"""One tracker sample as a row of floats: the layout the recorder checks and the store packs.

``t, x, y, z, qx, qy, qz, qw, quality, process_on, process_level`` (seconds, metres, quaternion
x, y, z, w, the tracker's quality, the tool's process state 1/0 and level 0..1), NaN for an absent
value ("not recorded": also every sample stored before the process columns existed, see
:data:`LEGACY_N_COLUMNS`). :mod:`skillcell.service.ingest.tracker_batch` decodes payloads into such
rows, the recorder counts them, and :mod:`.store` writes them as packed float64 blocks and reads
them back (also from the per-sample ``samples`` table, whose columns carry the same names).
"""

from __future__ import annotations

COLUMNS = (
    "t", "x", "y", "z", "qx", "qy", "qz", "qw", "quality", "process_on", "process_level"
)  # fmt: skip
T, X, Y, Z, QX, QY, QZ, QW, QUALITY, PROCESS_ON, PROCESS_LEVEL = range(len(COLUMNS))
N_COLUMNS = len(COLUMNS)
#: Columns of the sample blocks written before the process signal (schema version 2).
LEGACY_N_COLUMNS = 9
