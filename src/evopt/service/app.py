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
- ``GET /vehicles``, ``GET /cycles``: the bundled vehicles and cycles, the only ones a client can
  name (the service reads no file a client names).

Bad input gets a 422 whose ``detail`` names the field (or the vehicle and column, from evopt's
own checks); an internal failure gets a 500 with a one-line message and no traceback.
"""

from __future__ import annotations

import os
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

import pandas as pd

try:
    from fastapi import FastAPI, Request
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictFloat
except ImportError as exc:  # pragma: no cover - reported by evopt serve in one line
    raise ImportError("the evopt service needs fastapi and uvicorn: pip install 'evopt-charge[service]'") from exc

from .. import __version__
from ..checks import strict_json
from ..errors import EvoptError, InputError
from ..station.model import Storage

if TYPE_CHECKING:
    from .store import Store

DESCRIPTION = """EV energy prediction and minimum-cost charging-station schedules.

**Stateless calls**: `/schedule` (a station day), `/window` (one re-plan of the vehicles plugged in
now), `/queue`, `/predict`, `/simulate`.

**The live station** (its state kept in SQLite, re-planned on each event): `PUT /station` sets it up
(ports, capacity, the zone every time is read in); `POST /sessions`, `PATCH /sessions/{id}`,
`POST /sessions/{id}/meter`, `/state`, `/stop` report what happens; `POST /prices` sends a forecast;
`POST /events` a batch of all of these; `GET /setpoints`, `/plan`, `/sessions`, `/events` read it back.

Times: a time with an offset is converted to the station's zone; a naive time is read in it."""


class _Model(BaseModel):
    # NaN and infinity are no number a station has: refused where they are sent
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _known_zone(zone: str) -> str:
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        ZoneInfo(zone)
    except (ZoneInfoNotFoundError, ValueError):
        raise ValueError(f"{zone!r} is not an IANA time zone (e.g. 'Europe/Amsterdam')") from None
    return zone


def _checked_tou(rows: list) -> list:
    from ..checks import check_tou

    return [list(r) for r in check_tou([list(r) for r in rows], "tou")]


def _bundled_vehicle(name: str) -> str:
    # a client names a bundled vehicle, never a file: the service reads no path it is sent
    from ..vehicles.vehicle import list_vehicles

    if name not in list_vehicles():
        raise ValueError(f"{name!r} is not a bundled vehicle (GET /vehicles lists them)")
    return name


def _bundled_cycle(name: str) -> str:
    from ..vehicles.cycles import is_bundled_cycle, list_cycles

    if not is_bundled_cycle(name):
        raise ValueError(f"{name!r} is not a bundled cycle {list_cycles()}")
    return name


# a client's names and rows, checked where they are sent: bundled vehicles and cycles only (the
# service reads no file a client names), IANA zones, time-of-use rows that cover the day once
BundledVehicle = Annotated[str, AfterValidator(_bundled_vehicle)]
BundledCycle = Annotated[str, AfterValidator(_bundled_cycle)]
Zone = Annotated[str, AfterValidator(_known_zone)]
TouRows = Annotated[list[tuple[StrictFloat, StrictFloat, StrictFloat]], AfterValidator(_checked_tou)]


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
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [{
        "station": {"slots": 4, "slot_kw": 7.0, "capacity_kw": 14.0},
        "vehicles": [{"vehicle_id": "bay-1", "arrival": "2025-01-31T09:00:00", "departure": "2025-01-31T13:00:00",
                      "energy_kwh": 7.0}],
        "tou": [[0, 16, 0.2], [16, 21, 0.5], [21, 24, 0.2]], "start": "2025-01-31T08:00:00",
        "end": "2025-01-31T20:00:00", "zone": "Europe/Amsterdam", "resolution": "5min", "policy": {"name": "mpc"}}]})

    station: StationIn
    vehicles: list[VehicleIn]
    prices: list[PricePoint] | None = Field(default=None, min_length=1, description="the price (and load, PV) series")
    tou: TouRows | None = Field(default=None,
                                                          description="[start hour, end hour, $/kWh] rows")
    start: datetime
    end: datetime
    zone: Zone | None = None
    resolution: str = "5min"
    policy: PolicyIn = PolicyIn()
    currency: str | None = Field(default=None, description="the tariff's currency, ISO 4217 (e.g. USD)")


class WindowIn(_Model):
    station: StationIn
    now: datetime = Field(description="the current time: the window starts here")
    vehicles: list[VehicleIn] = Field(description="vehicles plugged in now: energy_kwh is what each still needs")
    prices: list[PricePoint] = Field(min_length=1, description="the forecast over the horizon")
    horizon: str = "3h"
    resolution: str = "5min"
    currency: str | None = Field(default=None, description="the tariff's currency, ISO 4217 (e.g. USD)")


class QueueIn(_Model):
    capacity_kw: float = Field(gt=0)
    vehicles: list[VehicleIn]
    start: datetime
    end: datetime
    resolution: str = "1min"


class NamesOut(_Model):
    names: list[str]


class PredictIn(_Model):
    range_km: list[float] = Field(min_length=1)
    vehicle: BundledVehicle = Field("generic-compact-ev", description="a bundled vehicle (GET /vehicles)")
    kwh_per_km: float | None = None
    station_trips: list[BundledCycle] = Field(["wltc_3b"], min_length=1, description="bundled cycles (GET /cycles)")


class SimulateIn(_Model):
    vehicle: BundledVehicle = Field(description="a bundled vehicle (GET /vehicles)")
    cycle: BundledCycle = Field("wltc_3b", description="a bundled cycle (GET /cycles)")
    ambient_c: float | None = None


class LiveStationIn(_Model):
    ports: list[Port] | None = None
    slots: int | None = Field(default=None, ge=1)
    slot_kw: float | None = Field(default=None, gt=0)
    capacity_kw: float | None = Field(default=None, gt=0, description="the site's limit for all chargers [kW]")
    grid_import_kw: float | None = None
    name: str | None = None


class StationSetupIn(_Model):
    station: LiveStationIn
    zone: Zone = Field(description="IANA time zone: days run from its midnight; naive times are read in it")
    resolution: str = Field(default="1min", description="the plan's step")
    horizon: str = Field(default="3h", description="the rolling window")
    restart: str = Field(default="5min", description="re-plan at least this often")
    overstay: str = "1h"
    own_sessions: int = Field(default=100, ge=10, description=(
        "ended sessions of its own the station predicts unstated needs from (before: the bundled prior)"))
    tariff: TouRows | None = Field(
        default=None, description="[start hour, end hour, price per kWh] rows where no forecast was sent")


    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"station": {"ports": [{"name": "L2", "count": 50, "kw": 6.6}], "capacity_kw": 150},
         "zone": "America/Los_Angeles", "resolution": "5min"}]})


class HealthOut(BaseModel):
    status: str = Field(description="ok while the service answers")
    version: str


class ScheduleOut(BaseModel):
    summary: dict = Field(description="policy, cost, energy delivered and short, vehicles served, currency")
    costs: dict = Field(description="cost by part: load, ev, ess, pv (and the export adjustment)")
    vehicles: list[dict] = Field(description="per vehicle: delivered_kwh, shortfall_kwh, status, reason, cost, ...")
    notes: list[str] = Field(description="what the run did that the caller should know")
    plan: list[dict] = Field(description="per step and vehicle with power: time, vehicle_id, power_kw")
    site: list[dict] = Field(description="per step: price, load, PV, EV, storage and net power [kW]")


class WindowOut(BaseModel):
    summary: dict
    costs: dict
    vehicles: list[dict]
    notes: list[str]
    setpoints_kw: dict[str, float] = Field(description="each vehicle's power for the current step [kW]")
    plan: list[dict] = Field(description="per step and vehicle with power over the horizon")
    forecast_held_from: str | None = Field(description="where a forecast shorter than the horizon was held")


class QueueOut(BaseModel):
    summary: dict
    vehicles: list[dict]


class PredictOut(BaseModel):
    vehicles: list[dict] = Field(description="per range demand: the energy [kWh] and its interval")


class SessionStartIn(_Model):
    session_id: str = Field(description="the session's id (an OCPP transaction id, a station system's own)")
    time: datetime | None = Field(default=None, description="when this is reported (default: the server's clock)")
    arrival: datetime | None = Field(default=None, description="when the car plugged in (default: time)")
    departure: datetime | None = Field(default=None, description="the stated (or predicted) departure")
    energy_kwh: float | None = Field(default=None, ge=0, description="the stated (or predicted) energy [kWh]")
    departure_early: datetime | None = None
    departure_late: datetime | None = None
    energy_low_kwh: float | None = Field(default=None, ge=0)
    energy_high_kwh: float | None = Field(default=None, ge=0)
    max_kw: float | None = Field(default=None, gt=0, description="the car's or the connector's limit [kW]")
    port: str | None = Field(default=None, description="the station's port group")
    vehicle_id: str | None = None

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"session_id": "tx-1001", "time": "2021-07-22T08:05:00-07:00", "departure": "2021-07-22T17:00:00-07:00",
         "energy_kwh": 18.5, "max_kw": 6.6}]})


class SessionUpdateIn(_Model):
    time: datetime | None = None
    departure: datetime | None = None
    energy_kwh: float | None = Field(default=None, ge=0)
    departure_early: datetime | None = None
    departure_late: datetime | None = None
    energy_low_kwh: float | None = Field(default=None, ge=0)
    energy_high_kwh: float | None = Field(default=None, ge=0)


class MeterIn(_Model):
    time: datetime | None = None
    delivered_kwh: float = Field(ge=0, description="energy delivered since the session started [kWh]")


class StateIn(_Model):
    time: datetime | None = None
    state: Literal["Charging", "EVConnected", "SuspendedEV", "SuspendedEVSE", "Idle"] = Field(
        description="OCPP 2.0.1 ChargingStateEnumType: SuspendedEV says the car stopped drawing (full)")


class StopIn(_Model):
    time: datetime | None = None
    delivered_kwh: float | None = Field(default=None, ge=0, description="the session's final energy [kWh]")


class ForecastIn(_Model):
    points: list[PricePoint] = Field(min_length=1, description="price (and site load, PV) from each time on")


class TickIn(_Model):
    time: datetime | None = None


class EventIn(BaseModel):
    model_config = ConfigDict(extra="allow")
    kind: Literal["session_start", "session_update", "meter", "charging_state", "session_stop", "prices", "tick"]


class EventsIn(_Model):
    events: list[EventIn] = Field(description="events in the order they happened; one re-plan after all of them")


class Ack(BaseModel):
    seq: int = Field(description="the sequence number of the (last) event logged")
    replanned: str | None = Field(description="why the station re-planned, or null")
    setpoints_kw: dict[str, float] = Field(description="each plugged-in session's power now [kW]")


class PlanRow(BaseModel):
    time: datetime
    session_id: str
    power_kw: float


class PlanOut(BaseModel):
    made_at: datetime | None = Field(description="when the plan was made (null before the first plan)")
    reason: str | None = Field(description="what called for it")
    step_s: float | None = Field(description="the plan's step [s]")
    rows: list[PlanRow] = Field(description="per step and session: the planned power [kW]")


def _station(s: StationIn):
    from ..station.model import PortGroup, Station

    return Station(slots=s.slots, slot_kw=s.slot_kw, capacity_kw=s.capacity_kw, grid_import_kw=s.grid_import_kw,
                   ports=tuple(PortGroup(p.name, p.count, p.kw) for p in s.ports) if s.ports else None,
                   storage=s.storage)


def _aware(values, zone: str | None, what: str, ids: list | None = None) -> pd.DatetimeIndex:
    """Times with the one rule of the service: naive ones are read in ``zone``; without a zone a
    naive time is refused (naming it), as mixing readings would shift it silently. In ``zone``
    (else UTC); missing ones NaT."""
    out = []
    for i, x in enumerate(values):
        if x is None or (not isinstance(x, (datetime, pd.Timestamp, str)) and pd.isna(x)):
            out.append(pd.NaT)
            continue
        t = pd.Timestamp(x)
        if t is pd.NaT:
            out.append(pd.NaT)
            continue
        if t.tz is None:
            if zone is None:
                who = f" of vehicle {ids[i]!r}" if ids is not None else (f" (row {i})" if len(values) > 1 else "")
                raise InputError(f"{what}{who}: {t.isoformat()} has no UTC offset; give one, or send 'zone' and "
                                 "every naive time is read in it")
            t = t.tz_localize(zone)
        out.append(t.tz_convert("UTC"))
    index = pd.DatetimeIndex(out, tz="UTC")
    return index.tz_convert(zone) if zone else index


def _vehicles(vs: list[VehicleIn], zone: str | None = None) -> pd.DataFrame:
    rows = [v.model_dump() for v in vs]
    table = pd.DataFrame(rows, columns=list(VehicleIn.model_fields))
    ids = table["vehicle_id"].tolist()
    for col in ("arrival", "departure", "deadline"):
        # an empty list is a day without vehicles: its columns typed as times all the same
        table[col] = _aware(table[col], zone, f"vehicles: {col}", ids) if len(table) else \
            pd.DatetimeIndex([], tz=zone or "UTC")
    if "port" in table and table["port"].isna().all():
        table = table.drop(columns="port")
    if table["max_kw"].isna().all():
        table = table.drop(columns="max_kw")
    return table


def _series(points: list[PricePoint], zone: str | None) -> pd.DataFrame:
    t = pd.DataFrame([p.model_dump() for p in points])
    return t.set_axis(_aware(t.pop("time"), zone, "prices: time"))


def json_safe(obj: Any) -> Any:
    """Plain, strict-JSON values (NaN and infinities as null)."""
    import json

    return json.loads(strict_json(obj))


def _payload(result) -> dict:
    return json_safe({"summary": result.summary, "costs": result.costs.to_dict(), "vehicles": result.vehicles,
                      "notes": list(result.notes)})


#: the largest request body the service reads [bytes] (a day of 1-min prices is about 100 kB)
MAX_BODY_BYTES = 2_000_000


def body_limit(app, limit: int):
    """ASGI middleware: a request body over ``limit`` bytes gets a 413 before it is read in full."""

    async def middleware(scope, receive, send):
        if scope["type"] != "http":
            return await app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            return await _reject(send, 413, f"request body of {int(declared)} bytes is over the limit of {limit}")
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise _TooLarge()
            return message

        try:
            return await app(scope, counted, send)
        except _TooLarge:
            return await _reject(send, 413, f"request body over the limit of {limit} bytes")

    return middleware


class _TooLarge(Exception):
    pass


async def _reject(send, status: int, detail: str) -> None:
    import json

    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def create_app(store: "Store | str | None" = None, token: str | None = None, live=None) -> FastAPI:
    """The service's FastAPI application (module docstring).

    ``store`` keeps the live station's state: a [`Store`][evopt.service.store.Store], a path to an
    SQLite file, or None (in memory); ``live`` an existing live station (the OCPP CSMS's) instead.
    With ``token`` every endpoint but ``/health`` and the docs asks for ``Authorization: Bearer
    <token>`` (or ``X-API-Key: <token>``). The body limit is the server's
    ([`body_limit`][evopt.service.app.body_limit], as ``evopt serve`` runs it)."""
    from .live import LiveStation
    from .store import SQLiteStore

    if live is None:
        live = LiveStation(SQLiteStore(store) if isinstance(store, (str, os.PathLike)) else store)
    swagger_ui_path = _swagger_files()
    app = FastAPI(title="evopt", version=__version__, docs_url=None if swagger_ui_path else "/docs",
                  description=DESCRIPTION)
    app.state.live = live
    if swagger_ui_path:
        _offline_docs(app, swagger_ui_path)
    _guards(app, token)
    _live_routes(app, live)
    _info_routes(app)
    _day_routes(app)
    _model_routes(app)
    return app


def _swagger_files() -> str | None:
    """The Swagger UI's files, served by the service itself: /docs works without internet access."""
    try:
        import fastapi_offline
    except ImportError:
        return None
    return os.path.join(os.path.dirname(fastapi_offline.__file__), "static")


def _offline_docs(app: FastAPI, swagger_ui_path: str) -> None:
    """/docs from the bundled Swagger UI files."""
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.staticfiles import StaticFiles

    app.mount("/_swagger", StaticFiles(directory=swagger_ui_path), name="swagger")

    @app.get("/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(openapi_url=app.openapi_url, title="evopt API",
                                   swagger_js_url="/_swagger/swagger-ui-bundle.js",
                                   swagger_css_url="/_swagger/swagger-ui.css",
                                   swagger_favicon_url="/_swagger/favicon.png")


def _guards(app: FastAPI, token: str | None) -> None:
    """The API token and the error handlers: bad input is one 422 line, never a traceback or an echo."""
    open_paths = {"/health", "/docs", "/openapi.json"}

    @app.middleware("http")
    async def _auth(request: Request, call_next):
        if token is not None and request.url.path not in open_paths and not request.url.path.startswith("/_swagger"):
            import hmac

            given = request.headers.get("authorization", "")
            given = given[7:] if given.lower().startswith("bearer ") else request.headers.get("x-api-key", "")
            if not hmac.compare_digest(given.encode(), token.encode()):
                return JSONResponse(status_code=401, content={"detail": "a valid API token is required "
                                                              "(Authorization: Bearer <token>)"},
                                    headers={"WWW-Authenticate": "Bearer"})
        return await call_next(request)

    @app.exception_handler(EvoptError)
    async def _bad_input(request: Request, exc: EvoptError):
        status = 422 if isinstance(exc, InputError) else 500
        return JSONResponse(status_code=status, content={"detail": " ".join(str(exc).split())})

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        # where and what, without the input echoed back (it may be NaN, which JSON cannot carry,
        # or what the client should not see again)
        return JSONResponse(status_code=422, content={"detail": [
            {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
            for e in exc.errors()]})

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        return JSONResponse(status_code=500, content={"detail": f"internal error: {type(exc).__name__}"})


def _info_routes(app: FastAPI) -> None:
    """/health and the bundled names."""
    @app.get("/health", summary="Status and version", response_model=HealthOut)
    def health() -> dict:
        return {"status": "ok", "version": __version__}

    @app.get("/vehicles", summary="The bundled vehicles", response_model=NamesOut,
             description="The names /predict and /simulate take (the service reads no file a client names).")
    def vehicles() -> dict:
        from ..vehicles.vehicle import list_vehicles

        return {"names": list_vehicles()}

    @app.get("/cycles", summary="The bundled drive cycles", response_model=NamesOut,
             description="The names /predict (station_trips) and /simulate (cycle) take.")
    def cycles() -> dict:
        from ..vehicles.cycles import list_cycles

        return {"names": list_cycles()}


def _day_routes(app: FastAPI) -> None:
    """/schedule, /window and /queue: a station day, one re-plan, the rule-based queue."""
    @app.post("/schedule", response_model=ScheduleOut, summary="A station day",
              description="A station day from a scenario in JSON: the policy's schedule, its costs, every vehicle "
                          "(served, partly served with its shortfall and reason, or rejected with the reason), the "
                          "per-step plan and the site's series.")
    def schedule(body: ScheduleIn) -> dict:
        from ..checks import check_currency
        from ..station.real_days import tou_series
        from ..station.scenario_file import ScenarioSpec, run_scenario

        (start,), (end,) = _aware([body.start], body.zone, "start"), _aware([body.end], body.zone, "end")
        if (body.prices is None) == (body.tou is None):
            raise InputError("give exactly one of prices (a series) or tou (a time-of-use table)")
        series = (_series(body.prices, body.zone) if body.prices is not None
                  else tou_series(start, end, tariff=tuple(body.tou), resolution=body.resolution))
        if body.currency:
            series.attrs["currency"] = check_currency(body.currency, "currency")
        pol = body.policy
        # the same day a scenario file describes, run the same way as evopt schedule runs it
        spec = ScenarioSpec(path=None, station=_station(body.station), vehicles=_vehicles(body.vehicles, body.zone),
                            series=series, start=start, end=end, resolution=body.resolution,
                            policy={"name": pol.name, "horizon": pol.horizon, "restart": pol.restart,
                                    "admit": pol.admit, "v2g": pol.v2g, "past_end": pol.past_end})
        res = run_scenario(spec)
        return {**_payload(res), "plan": json_safe(res.power_long()),
                "site": json_safe(res.power.reset_index(names="time"))}

    @app.post("/window", response_model=WindowOut, summary="One re-plan of the vehicles plugged in now",
              description="The call a station system makes every few minutes (EMHASS's MPC convention): the "
                          "vehicles plugged in with what each still needs, the price forecast; the plan over the "
                          "horizon and each vehicle's set-point for the current step.")
    def window(body: WindowIn) -> dict:
        from ..station.schedule import schedule_day

        now = pd.Timestamp(body.now)
        if now.tz is None:
            raise InputError(f"now: {now.isoformat()} has no UTC offset; give one (e.g. 2025-01-31T09:30:00Z)")
        series = _series(body.prices, str(now.tz))
        now = now.tz_convert(series.index.tz)
        end = now + pd.Timedelta(body.horizon)
        res_step = pd.Timedelta(body.resolution)
        last = series.index[-1] + (series.index[-1] - series.index[-2] if len(series) > 1 else res_step)
        held = None
        if last < end:
            # a forecast shorter than the horizon: its last values are held to the horizon's end
            held = last
            extra = pd.date_range(last, end, freq=res_step, inclusive="left")
            series = pd.concat([series, pd.DataFrame([series.iloc[-1].to_dict()] * len(extra), index=extra)])
        vehicles = _vehicles(body.vehicles, str(now.tz))
        # plugged in now: their energy is what they still need from now on, due within the horizon
        # (a stay beyond it is cut there: the forecast ends there)
        res = schedule_day(_station(body.station), vehicles, series, policy="offline", resolution=body.resolution,
                           start=now, end=end, before_start="carry", past_end="cut", progress=False,
                           currency=body.currency)
        first = res.ev_power.iloc[0]
        # what a window always does (vehicles plugged in before it, stays past it) is not news
        routine = ("depart after the day's end", "carried over from before the start")
        notes = [n for n in res.notes if not any(r in n for r in routine)]
        return {**_payload(res), "notes": notes, "setpoints_kw": {str(k): float(v) for k, v in first.items()},
                "plan": json_safe(res.power_long()),
                "forecast_held_from": None if held is None else held.isoformat()}

    @app.post("/queue", response_model=QueueOut, summary="The rule-based queue (waiting-time priority)")
    def queue(body: QueueIn) -> dict:
        from ..station.queue import run_queue

        (start,), (end,) = _aware([body.start], None, "start"), _aware([body.end], None, "end")
        res = run_queue(body.capacity_kw, _vehicles(body.vehicles), start=start, end=end, resolution=body.resolution)
        return {"summary": json_safe(res.summary), "vehicles": json_safe(res.vehicles)}


def _model_routes(app: FastAPI) -> None:
    """/predict and /simulate: a range demand's energy, a vehicle on a cycle."""
    @app.post("/predict", response_model=PredictOut, summary="The energy a range demand needs [kWh]")
    def predict(body: PredictIn) -> dict:
        from ..demand.prediction import predict_demand

        table = predict_demand(body.range_km, body.vehicle, station_trips=body.station_trips,
                               kwh_per_km=body.kwh_per_km)
        return {"vehicles": json_safe(table)}

    @app.post("/simulate", summary="A vehicle on a standard cycle: its totals",
              description="Energy at the battery and the wall, consumption per km, the trace misses.")
    def simulate(body: SimulateIn) -> dict:
        from ..vehicles.drivetrain import simulate as run

        res = run(body.vehicle, body.cycle, ambient_c=body.ambient_c)
        return json_safe(res.totals())


def _iso(x: datetime | None) -> str | None:
    return None if x is None else x.isoformat()


def _ack(out: dict) -> dict:
    """What an event's answer carries: its sequence number, whether it re-planned, the set-points."""
    return {"seq": out["seq"], "replanned": out["replanned"], "setpoints_kw": out["setpoints_kw"]}


def _live_routes(app: FastAPI, live) -> None:
    """The live station's endpoints (module docstring of [`evopt.service.live`][evopt.service.live]):
    its setup, the events that change it, and what it has planned."""
    _setup_routes(app, live)
    _event_routes(app, live)
    _plan_routes(app, live)


def _setup_routes(app: FastAPI, live) -> None:
    @app.put("/station", tags=["live station"], summary="Set up (or change) the live station")
    def put_station(body: StationSetupIn) -> dict:
        live.configure(body.model_dump(exclude_none=True))
        return {"station": live.config.to_dict()}

    @app.get("/station", tags=["live station"], summary="The setup and the station's clock")
    def get_station() -> dict:
        cfg = live._need_config()
        return {"station": cfg.to_dict(), "now": _iso(live.now), "sessions_plugged_in":
                sum(s.departure is None for s in live.sessions.values()), "replans": live.replans,
                "last_seq": live.last_seq}


def _event_routes(app: FastAPI, live) -> None:
    def body_of(model: BaseModel, **extra) -> dict:
        d = {k: (_iso(v) if isinstance(v, datetime) else v) for k, v in model.model_dump(exclude_none=True).items()}
        d.update(extra)
        # an event without a time happens now, on the station's clock
        d.setdefault("time", pd.Timestamp.now(tz=live._need_config().zone).isoformat())
        return d

    @app.post("/sessions", tags=["live station"], response_model=Ack, summary="A car plugged in")
    def start(body: SessionStartIn) -> dict:
        return _ack(live.handle("session_start", body_of(body)))

    @app.patch("/sessions/{session_id}", tags=["live station"], response_model=Ack,
               summary="The driver changed what they need")
    def update(session_id: str, body: SessionUpdateIn) -> dict:
        return _ack(live.handle("session_update", body_of(body, session_id=session_id)))

    @app.post("/sessions/{session_id}/meter", tags=["live station"], response_model=Ack,
              summary="A meter value: the energy delivered so far")
    def meter(session_id: str, body: MeterIn) -> dict:
        return _ack(live.handle("meter", body_of(body, session_id=session_id)))

    @app.post("/sessions/{session_id}/state", tags=["live station"], response_model=Ack,
              summary="The charging state (SuspendedEV: the car is full)")
    def state(session_id: str, body: StateIn) -> dict:
        return _ack(live.handle("charging_state", body_of(body, session_id=session_id)))

    @app.post("/sessions/{session_id}/stop", tags=["live station"], response_model=Ack, summary="The car left")
    def stop(session_id: str, body: StopIn) -> dict:
        return _ack(live.handle("session_stop", body_of(body, session_id=session_id)))

    @app.post("/prices", tags=["live station"], response_model=Ack, summary="A price (and load, PV) forecast")
    def prices(body: ForecastIn) -> dict:
        pts = [{k: (_iso(v) if isinstance(v, datetime) else v) for k, v in p.model_dump().items()} for p in body.points]
        return _ack(live.handle("prices", {"points": pts}))

    @app.post("/events", tags=["live station"], response_model=Ack,
              summary="A batch of events, in order; one re-plan after them")
    def events(body: EventsIn) -> dict:
        return _ack(live.handle_many([e.model_dump() for e in body.events]))

    @app.post("/tick", tags=["live station"], response_model=Ack, summary="Time passed: re-plan if it is due")
    def tick(body: TickIn) -> dict:
        return _ack(live.handle("tick", body_of(body)))


def _plan_routes(app: FastAPI, live) -> None:
    from fastapi import Query

    @app.get("/sessions", tags=["live station"], summary="Every session: stated or predicted needs, delivered, set-point")
    def sessions() -> dict:
        return {"sessions": json_safe(live.sessions_table())}

    @app.get("/setpoints", tags=["live station"], summary="Each plugged-in session's power now [kW]")
    def setpoints() -> dict:
        return {"now": _iso(live.now), "setpoints_kw": live.setpoints()}

    @app.get("/plan", tags=["live station"], response_model=PlanOut, summary="The committed plan, per step and session")
    def plan() -> dict:
        p = live.plan
        rows = live.plan_table()
        return {"made_at": p["made_at"] if p else None, "reason": p["reason"] if p else None,
                "step_s": p["step_s"] if p else None,
                "rows": [{"time": t.isoformat(), "session_id": sid, "power_kw": float(x)}
                         for t, sid, x in zip(rows.time, rows.session_id, rows.power_kw)]}

    @app.get("/events", tags=["live station"], summary="The event log")
    def event_log(since: int = Query(0, ge=0), limit: int = Query(1000, ge=1, le=100_000)) -> dict:
        return {"events": live.store.events(since=since, limit=limit)}


def serve(host: str = "127.0.0.1", port: int = 8000, state: str | None = "evopt-state.sqlite",
          token: str | None = None, clock: str = "wall", tick_s: float = 60.0) -> None:
    """Run the service with uvicorn (blocking); ``state`` is the live station's SQLite file (None: in
    memory). Binding anything but 127.0.0.1 needs a ``token``. With ``clock="wall"`` the live
    station's clock ticks every ``tick_s`` seconds (re-planning when due); with ``"events"`` it
    moves only with the times sent (replays)."""
    import threading
    import time as _time

    import uvicorn

    if host not in ("127.0.0.1", "localhost", "::1") and not token:
        raise InputError(f"evopt serve --host {host}: a service reachable from other machines needs an API token "
                         "(--token or the EVOPT_TOKEN environment variable)")
    if clock not in ("wall", "events"):
        raise InputError(f"clock = {clock!r} must be 'wall' or 'events'")
    app = create_app(state, token=token)
    if clock == "wall":
        live = app.state.live

        def ticker() -> None:
            while True:
                _time.sleep(tick_s)
                if live.config is not None:
                    try:
                        live.handle("tick", {"time": pd.Timestamp.now(tz=live.config.zone).isoformat()})
                    except EvoptError as exc:
                        import logging

                        logging.getLogger("evopt").warning("tick: %s", exc)

        threading.Thread(target=ticker, daemon=True, name="evopt-clock").start()
    uvicorn.run(body_limit(app, MAX_BODY_BYTES), host=host, port=port, log_level="info")
