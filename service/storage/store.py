"""SQLite store: demonstrations and their samples, skills with versions, learn reports.

One file in the data folder, WAL journal (readers never wait for the recorder), foreign keys on,
``PRAGMA user_version`` as the schema version with forward migrations, every write in a
transaction. Connections are per thread (``sqlite3`` objects must not cross threads). Arrays are
stored as ``np.save`` bytes. With ``synchronous=NORMAL`` a committed batch survives a crash of the
process (SIGKILL); only a power loss can lose the last transactions.

Samples: the recorder writes each flush as one ``sample_blocks`` row per demo (the samples packed
as float64, NaN for absent values), so a write costs per batch, not per sample; ``samples`` (one
row per sample) still holds what older versions recorded and what callers add as rows. Reading a
demo merges both by sequence number.
"""

from __future__ import annotations

import contextlib
import io
import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.skill import (
    ExcludedDemo,
    FeatureSetScore,
    GeneralizedTrajectory,
    LearnReport,
    ProcessProfile,
    ProcessSwitch,
    Skill,
)
from skillcell.service.storage.samples import (
    COLUMNS,
    LEGACY_N_COLUMNS,
    N_COLUMNS,
    PROCESS_LEVEL,
    PROCESS_ON,
    T,
)

DEMO_STATES = ("recording", "complete", "incomplete", "discarded")

# Each entry migrates from version i to i + 1.
_MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE demos (
        id INTEGER PRIMARY KEY,
        skill TEXT NOT NULL,
        tool TEXT NOT NULL,
        state TEXT NOT NULL CHECK (state IN ('recording', 'complete', 'incomplete', 'discarded')),
        started REAL NOT NULL,
        ended REAL NOT NULL DEFAULT 0,
        n_samples INTEGER NOT NULL DEFAULT 0,
        duration REAL NOT NULL DEFAULT 0,
        quality TEXT NOT NULL DEFAULT '{}',
        note TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX demos_by_skill ON demos (skill, state);
    CREATE TABLE samples (
        demo_id INTEGER NOT NULL REFERENCES demos (id) ON DELETE CASCADE,
        seq INTEGER NOT NULL,
        t REAL NOT NULL,
        x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
        qx REAL, qy REAL, qz REAL, qw REAL,
        quality REAL,
        PRIMARY KEY (demo_id, seq)
    ) WITHOUT ROWID;
    CREATE TABLE skill_names (
        name TEXT PRIMARY KEY,
        last_version INTEGER NOT NULL
    );
    CREATE TABLE skills (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL REFERENCES skill_names (name),
        version INTEGER NOT NULL,
        created REAL NOT NULL,
        task TEXT NOT NULL,
        features TEXT NOT NULL,
        demo_ids TEXT NOT NULL,
        crf_mean REAL NOT NULL,
        crf_std REAL NOT NULL,
        n_keypoints INTEGER NOT NULL,
        duration REAL NOT NULL,
        report TEXT NOT NULL,
        UNIQUE (name, version)
    );
    CREATE TABLE trajectories (
        skill_id INTEGER PRIMARY KEY REFERENCES skills (id) ON DELETE CASCADE,
        times BLOB NOT NULL,
        positions BLOB NOT NULL,
        orientations BLOB,
        keypoint_times BLOB NOT NULL,
        keypoint_positions BLOB NOT NULL
    );
    """,
    """
    CREATE TABLE sample_blocks (
        demo_id INTEGER NOT NULL REFERENCES demos (id) ON DELETE CASCADE,
        first_seq INTEGER NOT NULL,
        n INTEGER NOT NULL,
        t_first REAL NOT NULL,
        t_last REAL NOT NULL,
        data BLOB NOT NULL,
        PRIMARY KEY (demo_id, first_seq)
    ) WITHOUT ROWID;
    """,
    # The tool's process signal: two more sample columns (NULL / NaN = not recorded), blocks
    # say how many columns they pack (the old ones 9), a skill's trajectory its process profile.
    """
    ALTER TABLE samples ADD COLUMN process_on REAL;
    ALTER TABLE samples ADD COLUMN process_level REAL;
    ALTER TABLE sample_blocks ADD COLUMN n_columns INTEGER NOT NULL DEFAULT 9;
    ALTER TABLE trajectories ADD COLUMN process BLOB;
    """,
)
SCHEMA_VERSION = len(_MIGRATIONS)


class StoreError(RuntimeError):
    """The database cannot be used (newer schema, corrupt file)."""


class NotFoundError(KeyError):
    """No such demo, skill or version."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "not found"


@dataclass(frozen=True)
class DemoRecord:
    id: int
    skill: str
    tool: str
    state: str
    started: float
    ended: float
    n_samples: int
    duration: float
    quality: dict[str, Any]
    note: str


@dataclass(frozen=True)
class SkillRecord:
    name: str
    version: int
    created: float
    task: str
    features: str
    demo_ids: tuple[int, ...]
    crf_mean: float
    crf_std: float
    n_keypoints: int
    duration: float
    report: LearnReport
    n_versions: int = 1


# One sample row: (demo_id, seq, *samples.COLUMNS), None for absent values.
SampleRow = tuple[int, int, float, float, float, float, Any, Any, Any, Any, Any, Any, Any]


_BLOCK_DTYPE = np.dtype("<f8")


@dataclass(frozen=True)
class SampleBlock:
    """Consecutive samples of one demo, sequence numbers ``first_seq ..``."""

    demo_id: int
    first_seq: int
    data: np.ndarray  # shape (n, N_COLUMNS): samples.COLUMNS as float64, NaN for absent values

    def __len__(self) -> int:
        return int(self.data.shape[0])


@dataclass
class SampleBatch:
    """Samples to append (any demos, as rows or packed blocks), and some demos' counters/quality
    after them."""

    rows: list[SampleRow] = field(default_factory=list)
    progress: dict[int, tuple[int, float, dict[str, Any]]] = field(default_factory=dict)
    blocks: list[SampleBlock] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rows) + sum(len(block) for block in self.blocks)


def array_to_blob(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()


def blob_to_array(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(blob), allow_pickle=False)


def arrays_to_blob(arrays: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **arrays)
    return buffer.getvalue()


def blob_to_arrays(blob: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(blob), allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


def report_to_json(report: LearnReport) -> str:
    return json.dumps(asdict(report))


def report_from_json(text: str) -> LearnReport:
    """A stored report; fields added since default as for a report that learned from all its
    demos and screened none out (no migration: the report is JSON)."""
    data = json.loads(text)
    hmm = data.get("hmm")
    n_demos = int(data["n_demos"])
    return LearnReport(
        features=data["features"],
        n_demos=n_demos,
        n_keypoints=int(data["n_keypoints"]),
        n_states=int(data["n_states"]),
        crf=FeatureSetScore(tuple(data["crf"]["per_demo"])),
        hmm=FeatureSetScore(tuple(hmm["per_demo"])) if hmm else None,
        reference_demo=int(data["reference_demo"]),
        keypoint_times=tuple(tuple(times) for times in data["keypoint_times"]),
        seconds=dict(data.get("seconds", {})),
        warnings=tuple(data.get("warnings", ())),
        used_demos=tuple(int(i) for i in data.get("used_demos", ())),  # (): all (learned_from)
        excluded_demos=tuple(
            ExcludedDemo(int(e["index"]), str(e["name"]), float(e["distance"]), str(e["reason"]))
            for e in data.get("excluded_demos", ())
        ),
        n_clusters=int(data.get("n_clusters", 0)),
        placed_keypoints=int(data.get("placed_keypoints", 0)),
        process_switches=tuple(
            ProcessSwitch(
                bool(e["on"]),
                float(e["time"]),
                float(e["path_mm"]),
                float(e["spread_mm"]),
                int(e["n_demos"]),
            )
            for e in data.get("process_switches", ())
        ),
        process_demos=int(data.get("process_demos", 0)),
    )


class Store:
    """The skillcell database at ``path`` (created and migrated on first use)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._local = threading.local()
        # Each thread's connection, by thread: one of a finished thread is closed when the next
        # is opened (a per-request thread each left 3 open files and its cache behind: +6 fds
        # a record/learn/execute/export cycle in benchmarks/soak.py).
        self._all: dict[threading.Thread, sqlite3.Connection] = {}
        self._all_lock = threading.Lock()
        self._migrate()

    # --- connections ------------------------------------------------------------------------
    def connection(self) -> sqlite3.Connection:
        """This thread's connection."""
        con = getattr(self._local, "con", None)
        if con is None:
            # check_same_thread off: only its own thread uses it, but another closes it.
            con = sqlite3.connect(
                self.path, timeout=10.0, isolation_level=None, check_same_thread=False
            )
            con.execute("PRAGMA journal_mode=WAL")
            con.execute("PRAGMA synchronous=NORMAL")
            con.execute("PRAGMA foreign_keys=ON")
            con.execute("PRAGMA busy_timeout=10000")
            self._local.con = con
            with self._all_lock:
                for thread in [t for t in self._all if not t.is_alive()]:
                    with contextlib.suppress(sqlite3.Error):
                        self._all.pop(thread).close()
                self._all[threading.current_thread()] = con
        return con

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` … ``COMMIT`` (rolled back on error)."""
        con = self.connection()
        con.execute("BEGIN IMMEDIATE")
        try:
            yield con
        except BaseException:
            con.execute("ROLLBACK")
            raise
        con.execute("COMMIT")

    def has_table(self, name: str) -> bool:
        """Whether a table exists (the tables components add beside the schema)."""
        row = self.connection().execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?", (name,)
        )
        return row.fetchone() is not None

    def close(self) -> None:
        with self._all_lock:
            for con in self._all.values():
                with contextlib.suppress(sqlite3.Error):
                    con.close()
            self._all.clear()
        self._local = threading.local()

    def _migrate(self) -> None:
        with self.transaction() as con:
            version = con.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path} has schema version {version}, newer than this skillcell "
                    f"({SCHEMA_VERSION})"
                )
            for step in range(version, SCHEMA_VERSION):
                for statement in _MIGRATIONS[step].split(";"):
                    if statement.strip():
                        con.execute(statement)
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    @property
    def schema_version(self) -> int:
        return int(self.connection().execute("PRAGMA user_version").fetchone()[0])

    # --- demos ------------------------------------------------------------------------------
    def recover_interrupted(self) -> list[int]:
        """Mark demos left "recording" (crash) as "incomplete"; recount their samples."""
        with self.transaction() as con:
            ids = [r[0] for r in con.execute("SELECT id FROM demos WHERE state = 'recording'")]
            for demo_id in ids:
                n, t0, t1 = con.execute(
                    "SELECT sum(n), min(t0), max(t1) FROM ("
                    "SELECT count(*) AS n, min(t) AS t0, max(t) AS t1 FROM samples "
                    "WHERE demo_id = ?1 UNION ALL "
                    "SELECT sum(n), min(t_first), max(t_last) FROM sample_blocks "
                    "WHERE demo_id = ?1)",
                    (demo_id,),
                ).fetchone()
                n = int(n or 0)
                quality = json.loads(
                    con.execute("SELECT quality FROM demos WHERE id = ?", (demo_id,)).fetchone()[0]
                )
                quality["note"] = "interrupted: the service stopped while recording"
                con.execute(
                    "UPDATE demos SET state = 'incomplete', n_samples = ?, duration = ?, "
                    "quality = ?, ended = ? WHERE id = ?",
                    (n, (t1 - t0) if n else 0.0, json.dumps(quality), time.time(), demo_id),
                )
        return ids

    def create_demo(self, skill: str, tool: str, note: str = "") -> int:
        with self.transaction() as con:
            cursor = con.execute(
                "INSERT INTO demos (skill, tool, state, started, note) "
                "VALUES (?, ?, 'recording', ?, ?)",
                (skill, tool, time.time(), note),
            )
            return int(cursor.lastrowid)

    def write_batch(self, batch: SampleBatch) -> None:
        """Append samples and update the demos' counters, in one transaction.

        A block has the sample columns of ``samples.COLUMNS`` or the first
        ``LEGACY_N_COLUMNS`` of them (no process signal: read back as "not recorded"); its
        width is stored with it. Any other width is a ValueError and nothing is written.
        """
        for b in batch.blocks:
            if b.data.ndim != 2 or b.data.shape[1] not in (LEGACY_N_COLUMNS, N_COLUMNS):
                raise ValueError(
                    f"demo {b.demo_id}: a sample block needs {N_COLUMNS} columns "
                    f"({', '.join(COLUMNS)}) or the first {LEGACY_N_COLUMNS}, got shape "
                    f"{b.data.shape}"
                )
        blocks = [
            (
                b.demo_id,
                b.first_seq,
                len(b),
                float(b.data[0, T]),
                float(b.data[-1, T]),
                np.ascontiguousarray(b.data, dtype=_BLOCK_DTYPE).tobytes(),
                b.data.shape[1],
            )
            for b in batch.blocks
            if len(b)
        ]
        with self.transaction() as con:
            if batch.rows:
                con.executemany(
                    f"INSERT INTO samples (demo_id, seq, {', '.join(COLUMNS)}) "
                    f"VALUES ({', '.join('?' * (N_COLUMNS + 2))})",
                    # Rows without the later columns (the process signal): not recorded.
                    [tuple(r) + (None,) * (N_COLUMNS + 2 - len(r)) for r in batch.rows],
                )
            if blocks:
                con.executemany(
                    "INSERT INTO sample_blocks (demo_id, first_seq, n, t_first, t_last, data, "
                    "n_columns) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    blocks,
                )
            for demo_id, (n_samples, duration, quality) in batch.progress.items():
                con.execute(
                    "UPDATE demos SET n_samples = ?, duration = ?, quality = ? WHERE id = ?",
                    (n_samples, duration, json.dumps(quality), demo_id),
                )

    def finish_demo(
        self,
        demo_id: int,
        state: str,
        n_samples: int,
        duration: float,
        quality: dict[str, Any],
    ) -> None:
        """Set a demo's final state and counters."""
        if state not in DEMO_STATES:
            raise ValueError(f"unknown demo state {state!r}")
        with self.transaction() as con:
            con.execute(
                "UPDATE demos SET state = ?, n_samples = ?, duration = ?, quality = ?, ended = ? "
                "WHERE id = ?",
                (state, n_samples, duration, json.dumps(quality), time.time(), demo_id),
            )

    @staticmethod
    def _demo(row: Sequence[Any]) -> DemoRecord:
        return DemoRecord(
            id=int(row[0]),
            skill=row[1],
            tool=row[2],
            state=row[3],
            started=float(row[4]),
            ended=float(row[5]),
            n_samples=int(row[6]),
            duration=float(row[7]),
            quality=json.loads(row[8]),
            note=row[9],
        )

    _DEMO_COLUMNS = "id, skill, tool, state, started, ended, n_samples, duration, quality, note"

    def list_demos(self, skill: str | None = None, state: str | None = None) -> list[DemoRecord]:
        clauses, args = [], []
        if skill is not None:
            clauses.append("skill = ?")
            args.append(skill)
        if state is not None:
            clauses.append("state = ?")
            args.append(state)
        where = f"WHERE {' AND '.join(clauses)}" if clauses else ""
        rows = self.connection().execute(
            f"SELECT {self._DEMO_COLUMNS} FROM demos {where} ORDER BY id", args
        )
        return [self._demo(r) for r in rows]

    def get_demo(self, demo_id: int) -> DemoRecord:
        row = (
            self.connection()
            .execute(f"SELECT {self._DEMO_COLUMNS} FROM demos WHERE id = ?", (demo_id,))
            .fetchone()
        )
        if row is None:
            raise NotFoundError(f"no demo with id {demo_id}")
        return self._demo(row)

    def delete_demo(self, demo_id: int) -> DemoRecord:
        """Delete a finished demo and its samples; refuse one being recorded."""
        demo = self.get_demo(demo_id)
        if demo.state == "recording":
            raise ValueError(f"demo {demo_id} is being recorded; stop or discard it first")
        with self.transaction() as con:
            users = [
                f"{name} v{version}"
                for name, version, ids in con.execute(
                    "SELECT name, version, demo_ids FROM skills ORDER BY name, version"
                )
                if demo_id in json.loads(ids)
            ]
            if users:  # the skill's preview, export and provenance need its demos
                shown = ", ".join(users[:5]) + (f" and {len(users) - 5} more" if users[5:] else "")
                raise ValueError(
                    f"demo {demo_id} is what skill {shown} was learned from: delete "
                    "those versions first"
                )
            con.execute("DELETE FROM demos WHERE id = ?", (demo_id,))
        return demo

    def load_demonstration(self, demo_id: int) -> Demonstration:
        """The demo's samples as a Demonstration, times from 0.

        Orientations are kept only when every sample has one; the process signal (on/off,
        level) likewise only when every sample has it ("not recorded" otherwise).
        """
        self.get_demo(demo_id)  # NotFoundError: a missing demo is never an empty one
        samples = self.demo_samples(demo_id)
        data = samples[:, :8]
        orientations = data[:, 4:8]
        has_orientation = data.shape[0] > 0 and bool(np.isfinite(orientations).all())
        on, level = samples[:, PROCESS_ON], samples[:, PROCESS_LEVEL]
        has_on = data.shape[0] > 0 and bool(np.isfinite(on).all())
        has_level = has_on and bool(np.isfinite(level).all())
        # Learning works on each demo's own time line, from 0 at its first sample.
        times = data[:, 0] - data[0, 0] if data.shape[0] else data[:, 0]
        return Demonstration(
            times=times,
            positions=data[:, 1:4],
            orientations=orientations if has_orientation else None,
            name=f"demo {demo_id}",
            process_on=on if has_on else None,
            process_level=level if has_level else None,
        )

    def demo_samples(self, demo_id: int) -> np.ndarray:
        """Every stored sample of a demo by sequence number.

        Returns
        -------
        array, shape (n_samples, N_COLUMNS)
            ``samples.COLUMNS`` (t, x, y, z, qx, qy, qz, qw, quality, process_on,
            process_level); NaN for absent values.
        """
        con = self.connection()
        rows = con.execute(
            f"SELECT seq, {', '.join(COLUMNS)} FROM samples WHERE demo_id = ?",
            (demo_id,),
        ).fetchall()
        parts: list[tuple[int, np.ndarray]] = []
        if rows:
            table = np.array([[np.nan if v is None else v for v in r] for r in rows], dtype=float)
            parts.extend((int(r[0]), r[1:].reshape(1, -1)) for r in table)
        for first_seq, n, n_columns, blob in con.execute(
            "SELECT first_seq, n, n_columns, data FROM sample_blocks WHERE demo_id = ?",
            (demo_id,),
        ):
            block = np.frombuffer(blob, dtype=_BLOCK_DTYPE).reshape(n, n_columns)
            if n_columns < N_COLUMNS:  # recorded before the later columns: NaN, not recorded
                block = np.hstack([block, np.full((n, N_COLUMNS - n_columns), np.nan)])
            parts.append((int(first_seq), block[:, :N_COLUMNS]))
        if not parts:
            return np.empty((0, N_COLUMNS))
        parts.sort(key=lambda part: part[0])
        return np.concatenate([part[1] for part in parts]).astype(float)

    # --- skills -----------------------------------------------------------------------------
    def store_skill(
        self,
        name: str,
        skill: Skill,
        *,
        demo_ids: Sequence[int],
        task: str,
        also: Callable[[sqlite3.Connection, int], None] | None = None,
    ) -> int:
        """Store a new version of ``name``; return its version number (never reused).

        ``also(connection, version)`` runs in the same transaction (a copy's provenance).
        """
        trajectory, report = skill.trajectory, skill.report
        times = np.asarray(trajectory.times, dtype=float)
        with self.transaction() as con:
            con.execute(
                "INSERT INTO skill_names (name, last_version) VALUES (?, 1) "
                "ON CONFLICT (name) DO UPDATE SET last_version = last_version + 1",
                (name,),
            )
            version = int(
                con.execute(
                    "SELECT last_version FROM skill_names WHERE name = ?", (name,)
                ).fetchone()[0]
            )
            cursor = con.execute(
                "INSERT INTO skills (name, version, created, task, features, demo_ids, crf_mean, "
                "crf_std, n_keypoints, duration, report) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    name,
                    version,
                    time.time(),
                    task,
                    report.features,
                    json.dumps([int(i) for i in demo_ids]),
                    report.crf.mean,
                    report.crf.std,
                    len(trajectory.keypoint_times),
                    float(times[-1] - times[0]) if times.size else 0.0,
                    report_to_json(report),
                ),
            )
            orientations = trajectory.orientations
            process = trajectory.process
            con.execute(
                "INSERT INTO trajectories (skill_id, times, positions, orientations, "
                "keypoint_times, keypoint_positions, process) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    cursor.lastrowid,
                    array_to_blob(times),
                    array_to_blob(np.asarray(trajectory.positions, dtype=float)),
                    None if orientations is None else array_to_blob(np.asarray(orientations)),
                    array_to_blob(np.asarray(trajectory.keypoint_times, dtype=float)),
                    array_to_blob(np.asarray(trajectory.keypoint_positions, dtype=float)),
                    None if process is None else arrays_to_blob(process.as_arrays()),
                ),
            )
            if also is not None:
                also(con, version)
        return version

    _SKILL_COLUMNS = (
        "s.name, s.version, s.created, s.task, s.features, s.demo_ids, s.crf_mean, s.crf_std, "
        "s.n_keypoints, s.duration, s.report, "
        "(SELECT count(*) FROM skills o WHERE o.name = s.name)"
    )

    @staticmethod
    def _skill(row: Sequence[Any]) -> SkillRecord:
        return SkillRecord(
            name=row[0],
            version=int(row[1]),
            created=float(row[2]),
            task=row[3],
            features=row[4],
            demo_ids=tuple(int(i) for i in json.loads(row[5])),
            crf_mean=float(row[6]),
            crf_std=float(row[7]),
            n_keypoints=int(row[8]),
            duration=float(row[9]),
            report=report_from_json(row[10]),
            n_versions=int(row[11]),
        )

    def list_skills(self, all_versions: bool = False) -> list[SkillRecord]:
        """The latest version of every skill (or every version), by name then version."""
        latest = (
            ""
            if all_versions
            else "WHERE s.version = (SELECT max(version) FROM skills o WHERE o.name = s.name)"
        )
        rows = self.connection().execute(
            f"SELECT {self._SKILL_COLUMNS} FROM skills s {latest} ORDER BY s.name, s.version"
        )
        return [self._skill(r) for r in rows]

    def get_skill(self, name: str, version: int | None = None) -> SkillRecord:
        con = self.connection()
        if version is None:
            row = con.execute(
                f"SELECT {self._SKILL_COLUMNS} FROM skills s WHERE s.name = ? "
                "ORDER BY s.version DESC LIMIT 1",
                (name,),
            ).fetchone()
            if row is None:
                raise NotFoundError(f"unknown skill {name!r}")
        else:
            row = con.execute(
                f"SELECT {self._SKILL_COLUMNS} FROM skills s WHERE s.name = ? AND s.version = ?",
                (name, version),
            ).fetchone()
            if row is None:
                versions = self.skill_versions(name)
                if not versions:
                    raise NotFoundError(f"unknown skill {name!r}")
                raise NotFoundError(
                    f"skill {name!r} has no version {version}; versions: "
                    + ", ".join(str(v) for v in versions)
                )
        return self._skill(row)

    def skill_versions(self, name: str) -> list[int]:
        rows = self.connection().execute(
            "SELECT version FROM skills WHERE name = ? ORDER BY version", (name,)
        )
        return [int(r[0]) for r in rows]

    def get_trajectory(self, name: str, version: int) -> GeneralizedTrajectory:
        row = (
            self.connection()
            .execute(
                "SELECT t.times, t.positions, t.orientations, t.keypoint_times, "
                "t.keypoint_positions, t.process FROM trajectories t "
                "JOIN skills s ON s.id = t.skill_id "
                "WHERE s.name = ? AND s.version = ?",
                (name, version),
            )
            .fetchone()
        )
        if row is None:
            raise NotFoundError(f"skill {name!r} version {version} has no trajectory")
        return GeneralizedTrajectory(
            times=blob_to_array(row[0]),
            positions=blob_to_array(row[1]),
            orientations=None if row[2] is None else blob_to_array(row[2]),
            keypoint_times=blob_to_array(row[3]),
            keypoint_positions=blob_to_array(row[4]),
            process=None if row[5] is None else ProcessProfile.from_arrays(blob_to_arrays(row[5])),
        )

    def load_skill(self, name: str, version: int | None = None) -> tuple[SkillRecord, Skill]:
        """The record and the :class:`skillcell.learning.skill.Skill` (for the executor)."""
        record = self.get_skill(name, version)
        trajectory = self.get_trajectory(name, record.version)
        return record, Skill(trajectory=trajectory, report=record.report)

    def delete_skill(self, name: str, version: int) -> SkillRecord:
        record = self.get_skill(name, version)
        with self.transaction() as con:
            con.execute("DELETE FROM skills WHERE name = ? AND version = ?", (name, version))
        return record

    def counts(self) -> tuple[int, int]:
        """(number of demos, number of skill names with at least one version)."""
        con = self.connection()
        n_demos = con.execute("SELECT count(*) FROM demos").fetchone()[0]
        n_skills = con.execute("SELECT count(DISTINCT name) FROM skills").fetchone()[0]
        return int(n_demos), int(n_skills)


class ComponentTable:
    """A table a component keeps beside the store's schema (calibrations, provenance): created
    with ``schema`` on first use unless ``create`` is false (a reader of an older file)."""

    table: str
    schema: str

    def __init__(self, store: Store, create: bool = True) -> None:
        self._store = store
        if create:
            with store.transaction() as con:
                con.execute(self.schema)

    def exists(self) -> bool:
        """Whether the table is there (a read; ``create=False`` tables may lack it)."""
        return self._store.has_table(self.table)
