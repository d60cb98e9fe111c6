"""Read-only looks at a SQLite store: a digest of every row, the integrity check, one demo."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path


def store_snapshot(path: Path) -> str:
    """A digest of every row of every table (read-only connection, WAL included)."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10.0)
    try:
        digest = hashlib.sha256()
        tables = [
            r[0]
            for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name"
            )
        ]
        for table in tables:
            digest.update(table.encode())
            for row in con.execute(f"SELECT * FROM {table} ORDER BY 1, 2"):
                digest.update(repr(row).encode())
        return digest.hexdigest()
    finally:
        con.close()


def integrity_check(path: Path) -> str:
    con = sqlite3.connect(path, timeout=10.0)
    try:
        return str(con.execute("PRAGMA integrity_check").fetchone()[0])
    finally:
        con.close()


def demo_digest(db: Path, demo_id: int) -> tuple[str, int, str]:
    """(state, n_samples, digest of the sample rows) of one demo, read-only."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10.0)
    try:
        state, n = con.execute(
            "SELECT state, n_samples FROM demos WHERE id = ?", (demo_id,)
        ).fetchone()
        rows = con.execute(
            "SELECT seq, t, x, y, z FROM samples WHERE demo_id = ? ORDER BY seq", (demo_id,)
        ).fetchall()
        return str(state), int(n), hashlib.sha256(repr(rows).encode()).hexdigest()
    finally:
        con.close()
