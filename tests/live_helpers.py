"""What the live-station tests share: a real ACN day on the drivers' stated inputs, its reference
through the offline engine, and a service started as a subprocess on 127.0.0.1."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import httpx
import pandas as pd

from evopt.demand.sessions import get_predictor
from evopt.station.policies import MPC
from evopt.station.real_days import bundled_sessions
from evopt.station.schedule import schedule_day
from evopt.station.unfolding import with_known
from evopt.station.value import session_day_inputs

ZONE = "America/Los_Angeles"
DAY = pd.Timestamp("2021-07-22", tz=ZONE)


def stated_day(day: pd.Timestamp = DAY, intervals: bool = True):
    """(station, vehicles with the stated inputs as known, tariff series) of a 24-h ACN day;
    without ``intervals`` only the point values (what a car says over ISO 15118)."""
    log = bundled_sessions("acn")
    station, vehicles, series = session_day_inputs(log, day, hours=24)
    hist = log.vehicles[log.vehicles.departure <= day]
    known = with_known(vehicles, get_predictor("stated").fit(hist).predict(vehicles))
    if not intervals:
        known = known[[c for c in known.columns
                       if not c.startswith("known_") or c in ("known_departure", "known_energy_kwh")]]
    return station, known, series


def offline_engine(station, known, series):
    """The reference: the same day through schedule_day with the live station's policy."""
    return schedule_day(station, known, series, policy=MPC(admit="arrival"), resolution="5min", past_end="cut")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """An evopt command (``serve``, ``ocpp``) as a subprocess, up once ``health_url`` answers."""

    def __init__(self, args: list[str], health_url: str):
        self.args, self.health_url, self.proc = args, health_url, None

    def start(self) -> "Service":
        self.proc = subprocess.Popen([sys.executable, "-m", "evopt.cli", *self.args],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for _ in range(300):
            try:
                if httpx.get(self.health_url, timeout=0.5).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.05)
        self.proc.kill()
        raise RuntimeError(f"evopt {self.args[0]} did not start: {self.proc.stderr.read().decode()[-800:]}")

    def kill(self) -> None:
        self.proc.kill()  # SIGKILL
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)
