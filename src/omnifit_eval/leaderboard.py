"""The leaderboard: an SQLite file of runs and their per-sample results (standard library only).

Tables:

* ``runs``: one row per (method, split, split sha256, alignment, git commit, scope): method and version,
  split name and sha256, alignment, the summary of every metric (``<metric>_mean`` columns in cm,
  plus ``summary_json`` with mean / median / std / p90 / n), seconds per sample, machine, git
  commit, config hash, time, notes, the prediction cache folder, and the mean per-vertex error (``vertex_error``, float32 metres,
  for heat maps).
* ``samples``: per-sample metrics of each run (``run_id``, ``sample_id``, one column per metric,
  ``seconds``).

``scope`` is ``"full"`` (every sample of the split scored) or ``"subset"`` (fewer: ``--limit``, or fewer
samples computed than the split has; ``num_samples`` of ``split_samples``). Re-running the same method on the
same split, alignment and commit replaces its row of the same scope (and its samples); a subset run never
replaces a full one, and nothing else is touched. Every run is written in one ``BEGIN IMMEDIATE``
transaction, so two processes writing at once are serialised by SQLite's lock (the other waits up to
``timeout`` seconds) and a reader never sees half a run; a killed writer leaves the file as it was.

A file that is not a leaderboard (not SQLite, damaged, another program's database, an empty file opened for
reading) is refused with one ``ValueError`` before anything is written: it is left byte-identical. Readers
open the file read-only. Schema 1 files (no ``scope``) are read as they are (a run whose notes say "first N
of M samples" counts as a subset) and upgraded in place, in one transaction, by the first writer.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import sqlite3
import subprocess
import time
import urllib.parse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval.metrics import METRICS

__all__ = ["Leaderboard", "machine_description", "git_commit", "SCHEMA_VERSION"]

SCHEMA_VERSION = 2  # 2: runs.scope and runs.split_samples (1: a subset run replaced the full one)
SCOPES = ("full", "subset")
_RUN_COLS = ("method", "method_version", "split", "split_sha256", "source", "alignment", "num_samples",
             "seconds_per_sample", "machine", "git_commit", "config_hash", "created", "notes", "cache",
             "scope", "split_samples")
_V1_COLS = _RUN_COLS[:-2]
_SQLITE_MAGIC = b"SQLite format 3\x00"
_TABLES = {"meta", "runs", "samples"}
_V1_SUBSET = "notes LIKE '%first % of % samples%'"


def git_commit(cwd: str | os.PathLike | None = None) -> str:
    """The working tree's commit (short), with ``+dirty`` when tracked files changed; "unknown" outside git."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "src"], cwd=cwd, capture_output=True,
                               timeout=10).returncode != 0
        return rev + ("+dirty" if dirty else "")
    except Exception:  # noqa: BLE001 - no git, not a repository, ...
        return "unknown"


def machine_description() -> str:
    """CPU model and core count, e.g. "AMD EPYC 7B13, 2 cores"."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return f"{cpu}, {os.cpu_count()} cores"


class Leaderboard:
    """An SQLite leaderboard file.

    Args:
        path: the ``.sqlite`` file.
        timeout: seconds a writer waits for another writer's transaction.
        create: create the file (or upgrade a schema-1 file) when needed; ``False`` (readers: reports,
            ``leaderboard show``): the file must exist and is only ever opened read-only.
    Raises:
        FileNotFoundError: ``create=False`` and no file.
        ValueError: one line naming the file, when it is not a leaderboard this toolkit reads (the file is
            left as it was).
    """

    def __init__(self, path: str | os.PathLike, timeout: float = 60.0, create: bool = True) -> None:
        self.path = Path(path)
        self.timeout = timeout
        self.create = create
        if not create and not self.path.is_file():
            raise FileNotFoundError(f"leaderboard not found: {self.path}")
        self.schema = self._inspect()
        if create and self.schema != SCHEMA_VERSION:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self._connect() as con:
                self._create(con)
            self.schema = SCHEMA_VERSION

    def _refuse(self, what: str) -> ValueError:
        return ValueError(f"{self.path}: {what}; not read as a leaderboard and left as it is (pass another --db)")

    def _inspect(self) -> int | None:
        """The file's schema version, read without writing (None: no file, or an empty one a writer may fill)."""
        if not self.path.exists():
            return None
        if not self.path.is_file():
            raise self._refuse("is not a file")
        with open(self.path, "rb") as f:
            head = f.read(len(_SQLITE_MAGIC))
        if not head:
            if self.create:
                return None
            raise self._refuse("is an empty file (0 bytes)")
        if head != _SQLITE_MAGIC:
            raise self._refuse("is not an SQLite file (no SQLite header)")
        try:
            with contextlib.closing(self._read_only()) as con:
                check = [r[0] for r in con.execute("PRAGMA quick_check")]
                if check != ["ok"]:
                    raise self._refuse(f"is a damaged SQLite file ({' '.join(' '.join(check[:3]).split())})")
                tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                tables.discard("sqlite_sequence")
                if not tables and self.create:
                    return None
                if not _TABLES <= tables:
                    raise self._refuse(f"is an SQLite file with the tables {sorted(tables)}, not {sorted(_TABLES)}")
                row = con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
                cols = {r[1] for r in con.execute("PRAGMA table_info(runs)")}
        except sqlite3.DatabaseError as e:
            raise self._refuse(f"cannot be read as SQLite ({e})") from None
        ver = None if row is None else str(row[0])
        if ver not in ("1", str(SCHEMA_VERSION)):
            raise ValueError(f"{self.path}: field 'schema_version' is {ver}, this toolkit reads 1 and {SCHEMA_VERSION}; "
                             "use a new --db (the file was left as it is)")
        missing = set(_V1_COLS if ver == "1" else _RUN_COLS) - cols
        if missing:
            raise self._refuse(f"its table 'runs' lacks the column(s) {sorted(missing)}")
        return int(ver)

    def _read_only(self) -> sqlite3.Connection:
        uri = "file:" + urllib.parse.quote(str(self.path.resolve())) + "?mode=ro"
        return sqlite3.connect(uri, uri=True, timeout=self.timeout)

    @contextlib.contextmanager
    def _connect(self, write: bool = True) -> Iterator[sqlite3.Connection]:
        if not write:
            con = self._read_only()
        else:
            con = sqlite3.connect(self.path, timeout=self.timeout, isolation_level=None)
        try:
            if write:
                con.execute("PRAGMA foreign_keys = ON")
            yield con
        except sqlite3.DatabaseError as e:
            raise ValueError(f"{self.path}: leaderboard file error ({e})") from None
        finally:
            con.close()

    @staticmethod
    def _runs_ddl(table: str) -> str:
        metric_cols = ", ".join(f'"{m}_mean" REAL' for m in METRICS)
        return f"""CREATE TABLE IF NOT EXISTS {table} (
                run_id INTEGER PRIMARY KEY AUTOINCREMENT,
                method TEXT NOT NULL, method_version TEXT, split TEXT NOT NULL, split_sha256 TEXT NOT NULL,
                source TEXT, alignment TEXT NOT NULL, num_samples INTEGER, seconds_per_sample REAL,
                machine TEXT, git_commit TEXT NOT NULL, config_hash TEXT, created TEXT, notes TEXT, cache TEXT,
                scope TEXT NOT NULL DEFAULT 'full', split_samples INTEGER,
                {metric_cols}, summary_json TEXT, vertex_error BLOB,
                UNIQUE (method, split, split_sha256, alignment, git_commit, scope))"""

    def _create(self, con: sqlite3.Connection) -> None:
        """Create the tables (an empty or new file) or upgrade schema 1 to 2, in one transaction."""
        sample_cols = ", ".join(f'"{m}" REAL' for m in METRICS)
        con.execute("PRAGMA foreign_keys = OFF")  # the upgrade drops and renames 'runs' under 'samples'
        con.execute("BEGIN IMMEDIATE")
        try:
            con.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            con.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            ver = con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0]
            if str(ver) == "1":  # another writer may have upgraded it meanwhile: decided inside the lock
                old = [f"{m}_mean" for m in METRICS] + ["summary_json", "vertex_error"]
                cols = ["run_id", *_V1_COLS, *old]
                con.execute(self._runs_ddl("runs_v2"))
                con.execute(f"INSERT INTO runs_v2 ({_quoted(cols)}, scope) SELECT {_quoted(cols)}, "
                            f"CASE WHEN {_V1_SUBSET} THEN 'subset' ELSE 'full' END FROM runs")
                con.execute("DROP TABLE runs")
                con.execute("ALTER TABLE runs_v2 RENAME TO runs")
                con.execute("UPDATE meta SET value=? WHERE key='schema_version'", (str(SCHEMA_VERSION),))
            con.execute(self._runs_ddl("runs"))
            con.execute(f"""CREATE TABLE IF NOT EXISTS samples (
                run_id INTEGER NOT NULL REFERENCES runs(run_id) ON DELETE CASCADE,
                sample_id TEXT NOT NULL, {sample_cols}, seconds REAL,
                PRIMARY KEY (run_id, sample_id))""")
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        finally:
            con.execute("PRAGMA foreign_keys = ON")

    def record_run(self, run: dict[str, Any], samples: list[dict[str, Any]], summary: dict[str, dict],
                   vertex_error: np.ndarray | None = None) -> int:
        """Insert (or replace) one run and its samples in one transaction; returns its run_id.

        Args:
            run: the ``_RUN_COLS`` fields (``created`` / ``machine`` / ``git_commit`` filled in when absent;
                ``scope`` "full" unless given).
            samples: per sample {"sample_id", metric keys..., "seconds"}.
            summary: {metric: {"mean", "median", "std", "p90", "n"}} (from :func:`omnifit_eval.metrics.summarize`).
            vertex_error: optional [V] mean per-vertex error, metres.
        """
        row = dict(run)
        row.setdefault("created", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        row.setdefault("machine", machine_description())
        row.setdefault("git_commit", git_commit())
        row["scope"] = row.get("scope") or "full"
        if row["scope"] not in SCOPES:
            raise ValueError(f"leaderboard run: field 'scope' must be one of {list(SCOPES)}, got {row['scope']!r}")
        if not self.create:
            raise ValueError(f"{self.path}: opened for reading only")
        missing = [k for k in ("method", "split", "split_sha256", "alignment") if not row.get(k)]
        if missing:
            raise ValueError(f"leaderboard run: field(s) {missing} missing")
        cols = list(_RUN_COLS) + [f"{m}_mean" for m in METRICS] + ["summary_json", "vertex_error"]
        vals = [row.get(k) for k in _RUN_COLS] + [(summary.get(m) or {}).get("mean") for m in METRICS]
        vals += [json.dumps(summary, sort_keys=True),
                 None if vertex_error is None else np.asarray(vertex_error, np.float32).tobytes()]
        scols = ["run_id", "sample_id", *METRICS, "seconds"]
        with self._connect() as con:
            con.execute("BEGIN IMMEDIATE")
            try:
                con.execute("DELETE FROM runs WHERE method=? AND split=? AND split_sha256=? AND alignment=? AND git_commit=? "
                            "AND scope=?", (row["method"], row["split"], row["split_sha256"], row["alignment"],
                                            row["git_commit"], row["scope"]))
                cur = con.execute(f"INSERT INTO runs ({_quoted(cols)}) "
                                  f"VALUES ({', '.join('?' * len(cols))})", vals)
                run_id = int(cur.lastrowid)
                con.executemany(f"INSERT INTO samples ({_quoted(scols)}) "
                                f"VALUES ({', '.join('?' * len(scols))})",
                                [[run_id, str(s["sample_id"]), *[_num(s.get(m)) for m in METRICS], _num(s.get("seconds"))]
                                 for s in samples])
                con.execute("COMMIT")
            except BaseException:
                con.execute("ROLLBACK")
                raise
        return run_id

    def runs(self, split: str | None = None, method: str | None = None, alignment: str | None = None) -> list[dict[str, Any]]:
        """Runs as dicts (``summary`` parsed, ``vertex_error`` as a float32 array or None, ``scope``), newest first."""
        q = "SELECT *" + ("" if self.schema != 1 else f", CASE WHEN {_V1_SUBSET} THEN 'subset' ELSE 'full' END AS scope")
        q, args = q + " FROM runs WHERE 1=1", []
        for col, val in (("split", split), ("method", method), ("alignment", alignment)):
            if val is not None:
                q += f" AND {col}=?"
                args.append(val)
        if self.schema is None:  # an empty file a writer has not filled yet
            return []
        with self._connect(write=False) as con:
            con.row_factory = sqlite3.Row
            rows = [dict(r) for r in con.execute(q + " ORDER BY created DESC, run_id DESC", args)]
        for r in rows:
            r["summary"] = json.loads(r.pop("summary_json") or "{}")
            blob = r.pop("vertex_error")
            r["vertex_error"] = None if blob is None else np.frombuffer(blob, np.float32).copy()
        return rows

    def samples(self, run_id: int) -> list[dict[str, Any]]:
        """Per-sample rows of a run, in sample-id order."""
        if self.schema is None:
            return []
        with self._connect(write=False) as con:
            con.row_factory = sqlite3.Row
            return [dict(r) for r in con.execute("SELECT * FROM samples WHERE run_id=? ORDER BY sample_id", (run_id,))]

    def latest(self, split: str | None = None, alignment: str | None = None) -> list[dict[str, Any]]:
        """The newest run of each (method, split, alignment, scope): a full run and a subset run are both kept."""
        seen, out = set(), []
        for r in self.runs(split=split, alignment=alignment):
            key = (r["method"], r["split"], r["alignment"], r["scope"])
            if key not in seen:
                seen.add(key)
                out.append(r)
        return out


def _quoted(cols) -> str:
    return ", ".join(f'"{c}"' for c in cols)


def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None
