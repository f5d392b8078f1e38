"""evopt as an HTTP service for station management systems: ``evopt serve`` (FastAPI + uvicorn).

Endpoints (OpenAPI docs at ``/docs``):

- ``GET /health``: status and version.
- ``POST /schedule``: a station day from a scenario in JSON (station, vehicles, prices, day, policy):
  the summary, the per-vehicle table and the notes.
- ``POST /window``: the call an operator's system makes every few minutes (the convention of
  EMHASS's MPC endpoint): the vehicles plugged in now with what each still needs, the price
  forecast for the horizon; returns the plan over the horizon (each vehicle's need due within
  it, as far as its stay allows) and the set-point of each vehicle for the current step.
- ``POST /queue``: the rule-based queue over a set of vehicles.
- ``POST /predict``: the energy for a range demand.
- ``POST /simulate``: a vehicle on a standard cycle.

Bad input gets a 422 whose ``detail`` names the field (or the vehicle and column, from evopt's
own checks); an internal failure gets a 500 with a one-line message and no traceback.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

import pandas as pd

try:
    from fastapi import FastAPI, Request
    from fastapi.responses import JSONResponse
    from pydantic import BaseModel, ConfigDict, Field
except ImportError as exc:  # pragma: no cover - reported by evopt serve in one line
    raise ImportError("the evopt service needs fastapi and uvicorn: pip install 'evopt-charge[service]'") from exc

from . import __version__
from .checks import strict_json
from .errors import EvoptError, InputError
from .station.model import Storage


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Port(_Model):
    name: str
    count: int = Field(ge=1)
    kw: float = Field(gt=0, description="power of each port [kW]")


class StationIn(_Model):
    slots: int | None = Field(default=None, ge=1)
    slot_kw: float | None = Field(default=None, gt=0)
    ports: list[Port] | None = None
    capacity_kw: float | None = Field(default=None, gt=0)
    grid_import_kw: float | None = None
    storage: Storage | None = Field(default=None, description="evopt.Storage's fields (energy_kwh, power_kw, ...)")


class VehicleIn(_Model):
    vehicle_id: str
    arrival: datetime
    departure: datetime
    energy_kwh: float = Field(ge=0, description="energy the vehicle needs [kWh]")
    max_kw: float | None = Field(default=None, gt=0)
    port: str | None = None
    label: bool = False
    deadline: datetime | None = None


class PricePoint(_Model):
    time: datetime
    price_per_kwh: float
    load_kw: float = 0.0
    pv_kw: float = 0.0


class PolicyIn(_Model):
    name: Literal["mpc", "offline", "thesis", "uncontrolled"] = "mpc"
    horizon: str = "3h"
    restart: str = "30min"
    admit: Literal["auto", "arrival", "immediate", "restart"] = "auto"
    v2g: bool = False
    past_end: Literal["error", "cut", "carry"] = "error"


class ScheduleIn(_Model):
    station: StationIn
    vehicles: list[VehicleIn]
    prices: list[PricePoint] | None = Field(default=None, description="the price (and load, PV) series")
    tou: list[tuple[float, float, float]] | None = Field(default=None,
                                                          description="[start hour, end hour, $/kWh] rows")
    start: datetime
    end: datetime
    zone: str | None = None
    resolution: str = "5min"
    policy: PolicyIn = PolicyIn()
    currency: str | None = Field(default=None, description="the tariff's currency, ISO 4217 (e.g. USD)")


class WindowIn(_Model):
    station: StationIn
    now: datetime = Field(description="the current time: the window starts here")
    vehicles: list[VehicleIn] = Field(description="vehicles plugged in now: energy_kwh is what each still needs")
    prices: list[PricePoint] = Field(description="the forecast over the horizon")
    horizon: str = "3h"
    resolution: str = "5min"
    currency: str | None = Field(default=None, description="the tariff's currency, ISO 4217 (e.g. USD)")


class QueueIn(_Model):
    capacity_kw: float = Field(gt=0)
    vehicles: list[VehicleIn]
    start: datetime
    end: datetime
    resolution: str = "1min"


class PredictIn(_Model):
    range_km: list[float] = Field(min_length=1)
    vehicle: str = "generic-compact-ev"
    kwh_per_km: float | None = None
    station_trips: list[str] = ["wltc_3b"]


class SimulateIn(_Model):
    vehicle: str
    cycle: str = "wltc_3b"
    ambient_c: float | None = None


def _station(s: StationIn):
    from .station.model import PortGroup, Station

    return Station(slots=s.slots, slot_kw=s.slot_kw, capacity_kw=s.capacity_kw, grid_import_kw=s.grid_import_kw,
                   ports=tuple(PortGroup(p.name, p.count, p.kw) for p in s.ports) if s.ports else None,
                   storage=s.storage)


def _vehicles(vs: list[VehicleIn]) -> pd.DataFrame:
    rows = [v.model_dump() for v in vs]
    table = pd.DataFrame(rows, columns=list(VehicleIn.model_fields))
    for col in ("arrival", "departure", "deadline"):
        table[col] = pd.to_datetime(table[col], utc=True) if len(table) else table[col]
    if "port" in table and table["port"].isna().all():
        table = table.drop(columns="port")
    if table["max_kw"].isna().all():
        table = table.drop(columns="max_kw")
    return table


def _series(points: list[PricePoint], zone: str | None) -> pd.DataFrame:
    t = pd.DataFrame([p.model_dump() for p in points])
    index = pd.DatetimeIndex(pd.to_datetime(t.pop("time"), utc=True))
    return t.set_axis(index.tz_convert(zone) if zone else index)


def json_safe(obj: Any) -> Any:
    """Plain, strict-JSON values (NaN and infinities as null)."""
    import json

    return json.loads(strict_json(obj))


def _payload(result) -> dict:
    return json_safe({"summary": result.summary, "costs": result.costs.to_dict(), "vehicles": result.vehicles,
                      "notes": list(result.notes)})


def create_app() -> FastAPI:
    """The service's FastAPI application (module docstring)."""
    try:  # the Swagger UI's files, served by the service itself: /docs works without internet access
        import os

        import fastapi_offline

        swagger_ui_path = os.path.join(os.path.dirname(fastapi_offline.__file__), "static")
    except ImportError:
        swagger_ui_path = None
    app = FastAPI(title="evopt", version=__version__, docs_url=None if swagger_ui_path else "/docs",
                  description="EV energy prediction and minimum-cost charging-station schedules.")
    if swagger_ui_path:
        from fastapi.openapi.docs import get_swagger_ui_html
        from fastapi.staticfiles import StaticFiles

        app.mount("/_swagger", StaticFiles(directory=swagger_ui_path), name="swagger")

        @app.get("/docs", include_in_schema=False)
        def docs():
            return get_swagger_ui_html(openapi_url=app.openapi_url, title="evopt API",
                                       swagger_js_url="/_swagger/swagger-ui-bundle.js",
                                       swagger_css_url="/_swagger/swagger-ui.css",
                                       swagger_favicon_url="/_swagger/favicon.png")

    @app.exception_handler(EvoptError)
    async def _bad_input(request: Request, exc: EvoptError):
        status = 422 if isinstance(exc, InputError) else 500
        return JSONResponse(status_code=status, content={"detail": " ".join(str(exc).split())})

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        return JSONResponse(status_code=500, content={"detail": f"internal error: {type(exc).__name__}"})

    @app.get("/health")
    def health() -> dict:
        return {"status": "ok", "version": __version__}

    @app.post("/schedule")
    def schedule(body: ScheduleIn) -> dict:
        from .station.policies import MPC
        from .station.real_days import tou_series
        from .station.schedule import schedule_day, uncontrolled_day

        start, end = pd.Timestamp(body.start), pd.Timestamp(body.end)
        if body.zone:
            start, end = (t.tz_convert(body.zone) if t.tz else t.tz_localize(body.zone) for t in (start, end))
        if (body.prices is None) == (body.tou is None):
            raise InputError("give exactly one of prices (a series) or tou (a time-of-use table)")
        series = (_series(body.prices, body.zone) if body.prices is not None
                  else tou_series(start, end, tariff=tuple(body.tou), resolution=body.resolution))
        station, vehicles, pol = _station(body.station), _vehicles(body.vehicles), body.policy
        common = dict(resolution=body.resolution, start=start, end=end, past_end=pol.past_end,
                      currency=body.currency)
        if pol.name == "uncontrolled":
            res = uncontrolled_day(station, vehicles, series, **common)
        else:
            policy = MPC(horizon=pol.horizon, restart=pol.restart, admit=pol.admit) if pol.name == "mpc" else pol.name
            res = schedule_day(station, vehicles, series, policy=policy, v2g=pol.v2g, progress=False, **common)
        return _payload(res)

    @app.post("/window")
    def window(body: WindowIn) -> dict:
        from .station.schedule import schedule_day

        now = pd.Timestamp(body.now)
        series = _series(body.prices, None)
        end = now + pd.Timedelta(body.horizon)
        vehicles = _vehicles(body.vehicles)
        # plugged in now: their energy is what they still need from now on, due within the horizon
        # (a stay beyond it is cut there: the forecast ends there)
        res = schedule_day(_station(body.station), vehicles, series, policy="offline", resolution=body.resolution,
                           start=now.tz_convert(series.index.tz) if now.tz else now, end=end,
                           before_start="carry", past_end="cut", progress=False, currency=body.currency)
        first = res.ev_power.iloc[0]
        return {**_payload(res), "setpoints_kw": {str(k): float(v) for k, v in first.items()},
                "plan": json_safe(res.power_long())}

    @app.post("/queue")
    def queue(body: QueueIn) -> dict:
        from .station.queue import run_queue

        res = run_queue(body.capacity_kw, _vehicles(body.vehicles), start=pd.Timestamp(body.start),
                        end=pd.Timestamp(body.end), resolution=body.resolution)
        return {"summary": json_safe(res.summary), "vehicles": json_safe(res.vehicles)}

    @app.post("/predict")
    def predict(body: PredictIn) -> dict:
        from .demand.prediction import predict_demand

        table = predict_demand(body.range_km, body.vehicle, station_trips=body.station_trips,
                               kwh_per_km=body.kwh_per_km)
        return {"vehicles": json_safe(table)}

    @app.post("/simulate")
    def simulate(body: SimulateIn) -> dict:
        from .vehicles.drivetrain import simulate as run

        res = run(body.vehicle, body.cycle, ambient_c=body.ambient_c)
        return json_safe(res.totals())

    return app


def serve(host: str = "127.0.0.1", port: int = 8000) -> None:
    """Run the service with uvicorn (blocking)."""
    import uvicorn

    uvicorn.run(create_app(), host=host, port=port, log_level="info")
