"""Where a live station keeps its state: an append-only event log, the committed plans, the setup.

[`Store`][evopt.service.store.Store] is the interface (four methods and a config pair);
[`SQLiteStore`][evopt.service.store.SQLiteStore] keeps it in
one SQLite file in WAL mode (no server to start), [`MemoryStore`][evopt.service.store.MemoryStore] in memory (tests, a
replay).

An event is *acknowledged* when [`Store.append`][evopt.service.store.Store.append] returns: SQLite has committed it
with
``synchronous=FULL``, so neither a killed process (SIGKILL) nor a power cut loses it. The live
station's state is a function of its events (it is rebuilt from them on start), and each plan is
stored as it was made, so a restarted station gives back the same plan.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

from ..errors import InputError

SCHEMA_VERSION = 1


class Store(ABC):
    """The state a [`LiveStation`][evopt.service.live.LiveStation] needs kept (module docstring)."""

    @abstractmethod
    def append(self, kind: str, time: str, payload: dict) -> int:
        """Log one event durably; its sequence number (1, 2, ...)."""

    @abstractmethod
    def events(self, since: int = 0, limit: int | None = None) -> list[dict]:
        """Events with a sequence number above ``since``, oldest first: ``seq``, ``time``, ``kind``, ``payload``."""

    @abstractmethod
    def save_plan(self, plan: dict) -> int:
        """Store a plan as made (a JSON-able dict); its number."""

    @abstractmethod
    def latest_plan(self) -> dict | None:
        """The last plan stored, as stored, or None."""

    @abstractmethod
    def get_config(self) -> dict | None:
        """The station's setup, or None before it is configured."""

    @abstractmethod
    def set_config(self, config: dict) -> None:
        """Replace the station's setup."""

    def close(self) -> None:
        """Release the store's resources."""


class MemoryStore(Store):
    """A [`Store`][evopt.service.store.Store] in memory: nothing survives the process."""

    def __init__(self) -> None:
        self._events: list[dict] = []
        self._plans: list[dict] = []
        self._config: dict | None = None

    def append(self, kind: str, time: str, payload: dict) -> int:
        self._events.append({"seq": len(self._events) + 1, "time": time, "kind": kind,
                             "payload": json.loads(json.dumps(payload))})
        return len(self._events)

    def events(self, since: int = 0, limit: int | None = None) -> list[dict]:
        out = self._events[since:]
        return out[:limit] if limit is not None else out

    def save_plan(self, plan: dict) -> int:
        self._plans.append(json.loads(json.dumps(plan)))
        return len(self._plans)

    def latest_plan(self) -> dict | None:
        return self._plans[-1] if self._plans else None

    def get_config(self) -> dict | None:
        return self._config

    def set_config(self, config: dict) -> None:
        self._config = json.loads(json.dumps(config))


class SQLiteStore(Store):
    """A [`Store`][evopt.service.store.Store] in one SQLite file (WAL mode, ``synchronous=FULL``).

    ``keep_plans`` bounds the plans kept (the latest are kept; the event log is never pruned).
    Safe to share between threads (one connection behind a lock)."""

    def __init__(self, path: str | Path, keep_plans: int = 500) -> None:
        self.path = Path(path)
        self.keep_plans = int(keep_plans)
        if self.path.parent and not self.path.parent.exists():
            raise InputError(f"state database {self.path}: its folder {self.path.parent} does not exist")
        try:
            self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA busy_timeout=10000")
            with self._db:
                self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
                self._db.execute("CREATE TABLE IF NOT EXISTS events (seq INTEGER PRIMARY KEY, time TEXT NOT NULL, "
                                 "kind TEXT NOT NULL, payload TEXT NOT NULL)")
                self._db.execute("CREATE TABLE IF NOT EXISTS plans (id INTEGER PRIMARY KEY, body TEXT NOT NULL)")
                row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
                if row is None:
                    self._db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
                elif int(row[0]) != SCHEMA_VERSION:
                    raise InputError(f"state database {self.path}: schema version {row[0]}, this evopt reads "
                                     f"{SCHEMA_VERSION}")
        except sqlite3.DatabaseError as exc:
            raise InputError(f"state database {self.path}: {exc}") from None
        self._lock = threading.Lock()

    def append(self, kind: str, time: str, payload: dict) -> int:
        body = json.dumps(payload, allow_nan=False)
        with self._lock, self._db:
            cur = self._db.execute("INSERT INTO events (time, kind, payload) VALUES (?, ?, ?)", (time, kind, body))
            return int(cur.lastrowid)

    def events(self, since: int = 0, limit: int | None = None) -> list[dict]:
        sql = "SELECT seq, time, kind, payload FROM events WHERE seq > ? ORDER BY seq"
        args: tuple[Any, ...] = (int(since),)
        if limit is not None:
            sql += " LIMIT ?"
            args += (int(limit),)
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [{"seq": s, "time": t, "kind": k, "payload": json.loads(p)} for s, t, k, p in rows]

    def save_plan(self, plan: dict) -> int:
        body = json.dumps(plan, allow_nan=False)
        with self._lock, self._db:
            cur = self._db.execute("INSERT INTO plans (body) VALUES (?)", (body,))
            n = int(cur.lastrowid)
            self._db.execute("DELETE FROM plans WHERE id <= ?", (n - self.keep_plans,))
            return n

    def latest_plan(self) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT body FROM plans ORDER BY id DESC LIMIT 1").fetchone()
        return json.loads(row[0]) if row else None

    def get_config(self) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT value FROM meta WHERE key='config'").fetchone()
        return json.loads(row[0]) if row else None

    def set_config(self, config: dict) -> None:
        body = json.dumps(config, allow_nan=False)
        with self._lock, self._db:
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('config', ?)", (body,))

    def close(self) -> None:
        with self._lock:
            self._db.close()
