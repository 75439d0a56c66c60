"""The leaderboard: an SQLite file of runs and their per-sample results (standard library only).

Tables:

* ``runs``: one row per (method, split, split sha256, alignment, git commit): method and version,
  split name and sha256, alignment, the summary of every metric (``<metric>_mean`` columns in cm,
  plus ``summary_json`` with mean / median / std / p90 / n), seconds per sample, machine, git
  commit, config hash, time, notes, the prediction cache folder, and the mean per-vertex error (``vertex_error``, float32 metres,
  for heat maps).
* ``samples``: per-sample metrics of each run (``run_id``, ``sample_id``, one column per metric,
  ``seconds``).

Re-running the same method on the same split, alignment and commit replaces its row (and its
samples); nothing else is touched. Every run is written in one ``BEGIN IMMEDIATE`` transaction, so
two processes writing at once are serialised by SQLite's lock (the other waits up to ``timeout``
seconds) and a reader never sees half a run; a killed writer leaves the file as it was.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import sqlite3
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval.metrics import METRICS

__all__ = ["Leaderboard", "machine_description", "git_commit", "SCHEMA_VERSION"]

SCHEMA_VERSION = 1
_RUN_COLS = ("method", "method_version", "split", "split_sha256", "source", "alignment", "num_samples",
             "seconds_per_sample", "machine", "git_commit", "config_hash", "created", "notes", "cache")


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
    """An SQLite leaderboard file (created on first use).

    Args:
        path: the ``.sqlite`` file.
        timeout: seconds a writer waits for another writer's transaction.
    """

    def __init__(self, path: str | os.PathLike, timeout: float = 60.0) -> None:
        self.path = Path(path)
        self.timeout = timeout
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as con:
            self._create(con)

    @contextlib.contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        con = sqlite3.connect(self.path, timeout=self.timeout, isolation_level=None)
        try:
            con.execute("PRAGMA foreign_keys = ON")
            yield con
        finally:
            con.close()

    def _create(self, con: sqlite3.Connection) -> None:
        metric_cols = ", ".join(f'"{m}_mean" REAL' for m in METRICS)
        sample_cols = ", ".join(f'"{m}" REAL' for m in METRICS)
        con.execute("BEGIN IMMEDIATE")
        try:
            con.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            con.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            con.execute(f"""CREATE TABLE IF NOT EXISTS runs (
                run_id INTEGER PRIMARY KEY AUTOINCREMENT,
                method TEXT NOT NULL, method_version TEXT, split TEXT NOT NULL, split_sha256 TEXT NOT NULL,
                source TEXT, alignment TEXT NOT NULL, num_samples INTEGER, seconds_per_sample REAL,
                machine TEXT, git_commit TEXT NOT NULL, config_hash TEXT, created TEXT, notes TEXT, cache TEXT,
                {metric_cols}, summary_json TEXT, vertex_error BLOB,
                UNIQUE (method, split, split_sha256, alignment, git_commit))""")
            con.execute(f"""CREATE TABLE IF NOT EXISTS samples (
                run_id INTEGER NOT NULL REFERENCES runs(run_id) ON DELETE CASCADE,
                sample_id TEXT NOT NULL, {sample_cols}, seconds REAL,
                PRIMARY KEY (run_id, sample_id))""")
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        ver = con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0]
        if int(ver) != SCHEMA_VERSION:
            raise ValueError(f"{self.path}: field 'schema_version' is {ver}, this toolkit reads {SCHEMA_VERSION}; use a new --db")

    def record_run(self, run: dict[str, Any], samples: list[dict[str, Any]], summary: dict[str, dict],
                   vertex_error: np.ndarray | None = None) -> int:
        """Insert (or replace) one run and its samples in one transaction; returns its run_id.

        Args:
            run: the ``_RUN_COLS`` fields (``created`` / ``machine`` / ``git_commit`` filled in when absent).
            samples: per sample {"sample_id", metric keys..., "seconds"}.
            summary: {metric: {"mean", "median", "std", "p90", "n"}} (from :func:`omnifit_eval.metrics.summarize`).
            vertex_error: optional [V] mean per-vertex error, metres.
        """
        row = dict(run)
        row.setdefault("created", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        row.setdefault("machine", machine_description())
        row.setdefault("git_commit", git_commit())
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
                con.execute("DELETE FROM runs WHERE method=? AND split=? AND split_sha256=? AND alignment=? AND git_commit=?",
                            (row["method"], row["split"], row["split_sha256"], row["alignment"], row["git_commit"]))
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
        """Runs as dicts (``summary`` parsed, ``vertex_error`` as a float32 array or None), newest first."""
        q, args = "SELECT * FROM runs WHERE 1=1", []
        for col, val in (("split", split), ("method", method), ("alignment", alignment)):
            if val is not None:
                q += f" AND {col}=?"
                args.append(val)
        with self._connect() as con:
            con.row_factory = sqlite3.Row
            rows = [dict(r) for r in con.execute(q + " ORDER BY created DESC, run_id DESC", args)]
        for r in rows:
            r["summary"] = json.loads(r.pop("summary_json") or "{}")
            blob = r.pop("vertex_error")
            r["vertex_error"] = None if blob is None else np.frombuffer(blob, np.float32).copy()
        return rows

    def samples(self, run_id: int) -> list[dict[str, Any]]:
        """Per-sample rows of a run, in sample-id order."""
        with self._connect() as con:
            con.row_factory = sqlite3.Row
            return [dict(r) for r in con.execute("SELECT * FROM samples WHERE run_id=? ORDER BY sample_id", (run_id,))]

    def latest(self, split: str | None = None, alignment: str | None = None) -> list[dict[str, Any]]:
        """The newest run of each (method, split, alignment)."""
        seen, out = set(), []
        for r in self.runs(split=split, alignment=alignment):
            key = (r["method"], r["split"], r["alignment"])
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
