"""evopt as a service: the HTTP API for station systems and the live station behind it.

- `evopt.service.app`: the FastAPI application (``evopt serve``), stateless day and window
  calls and the live station's REST endpoints;
- [`evopt.service.live`][evopt.service.live]: [`LiveStation`][evopt.service.live.LiveStation], a station that keeps
its state (sessions, meter
  values, the committed plan, the event log) and re-plans on each event with the rolling policy;
- [`evopt.service.store`][evopt.service.store]: where that state lives,
[`SQLiteStore`][evopt.service.store.SQLiteStore] (one file, WAL mode) behind
  the small [`Store`][evopt.service.store.Store] interface.

The HTTP parts need the ``service`` extra (FastAPI, uvicorn); the live station and its store need
only the core dependencies.
"""

from __future__ import annotations

from typing import Any

from .store import MemoryStore, SQLiteStore, Store

__all__ = ["create_app", "serve", "LiveStation", "Store", "SQLiteStore", "MemoryStore"]


def __getattr__(name: str) -> Any:
    # FastAPI is an optional dependency: import the app only when asked for
    if name in ("create_app", "serve", "json_safe"):
        from . import app

        return getattr(app, name)
    if name == "LiveStation":
        from .live import LiveStation

        return LiveStation
    raise AttributeError(f"module 'evopt.service' has no attribute {name!r}")
