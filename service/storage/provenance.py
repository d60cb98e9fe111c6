"""Where a skill version copied from another cell came from, beside the store's own schema.

Table ``skill_provenance`` (one row per copied version, the SkillProvenance message in protobuf's
JSON mapping, readable with ``sqlite3``), created with ``CREATE TABLE IF NOT EXISTS`` like the
calibration table: an older data folder gains it, the store's ``user_version`` migrations are
untouched. A version that was learned in this cell has no row.
"""

from __future__ import annotations

import sqlite3

from google.protobuf import json_format

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.storage.store import ComponentTable

_SCHEMA = """
CREATE TABLE IF NOT EXISTS skill_provenance (
    name TEXT NOT NULL,
    version INTEGER NOT NULL,
    provenance TEXT NOT NULL,
    PRIMARY KEY (name, version)
)
"""


def copied_from(provenance: pb.SkillProvenance) -> str:
    """``<cell> v<version>`` (SkillSummary.copied_from)."""
    return f"{provenance.source_cell} v{provenance.source_version}"


class ProvenanceTable(ComponentTable):
    """Copied skill versions' provenance in the service's SQLite file."""

    table = "skill_provenance"
    schema = _SCHEMA

    @staticmethod
    def insert(
        con: sqlite3.Connection, name: str, version: int, provenance: pb.SkillProvenance
    ) -> None:
        """Write a row inside an open transaction (``Store.store_skill(also=...)``)."""
        con.execute(
            "INSERT INTO skill_provenance (name, version, provenance) VALUES (?, ?, ?)",
            (name, version, json_format.MessageToJson(provenance, indent=None)),
        )

    def get(self, name: str, version: int) -> pb.SkillProvenance | None:
        """The provenance of a copied version, None for one learned here."""
        if not self.exists():
            return None
        row = (
            self._store.connection()
            .execute(
                "SELECT provenance FROM skill_provenance WHERE name = ? AND version = ?",
                (name, version),
            )
            .fetchone()
        )
        return None if row is None else json_format.Parse(row[0], pb.SkillProvenance())

    def all(self) -> dict[tuple[str, int], pb.SkillProvenance]:
        """Every copied version's provenance by (name, version)."""
        if not self.exists():
            return {}
        rows = self._store.connection().execute(
            "SELECT name, version, provenance FROM skill_provenance"
        )
        return {
            (name, int(version)): json_format.Parse(text, pb.SkillProvenance())
            for name, version, text in rows
        }
