"""Scale-out on Dask (evopt.fleet): the same numbers as the serial path, a worker killed mid-run costs a
retry and not the run, bad units come out as rows with reasons, and the estimates hold the truth."""

import os
import signal
import threading
import time

import numpy as np
import pandas as pd
import pytest

import evopt
from evopt import fleet
from evopt.fleet.synthetic import REGEN_CAP_W

distributed = pytest.importorskip("distributed")  # the [fleet] extra, in the test extra
EST = dict(regen_cap_w=REGEN_CAP_W, friction_decel_mps2=9.0)


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fleet")
    truth = fleet.write_synthetic_fleet(folder, vehicles=8, trips=10, seed=3)
    return folder, truth


@pytest.fixture(scope="module")
def serial(fleet_dir):
    return fleet.characterise(fleet_dir[0], workers=0, **EST)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as c, distributed.Client(c) as client:
        yield client


def test_the_synthetic_truth_is_inside_the_intervals(fleet_dir, serial):
    # statistical: 8 vehicles x 10 parameters, each estimate within 4 standard errors of its truth
    _, truth = fleet_dir
    est = serial.set_index("vehicle_id")
    assert (est.status == "ok").all() and (est.trips == 10).all()
    names = list(truth.columns[1:])
    z = (est[names] - truth.set_index("vehicle_id")[names]) / est[[f"{n}_se" for n in names]].to_numpy()
    assert np.nanmax(np.abs(z.to_numpy())) < 4.0, z.abs().max()
    # and the sd of the z-scores is about 1 (honest standard errors): 80 values
    assert 0.6 < np.nanstd(z.to_numpy()) < 1.5


def test_dask_gives_the_serial_numbers(fleet_dir, serial, cluster):
    par = fleet.characterise(fleet_dir[0], client=cluster, progress=False, **EST)
    pd.testing.assert_frame_equal(par, serial)


def test_a_dask_dataframe_partitioned_by_vehicle_gives_the_same(fleet_dir, serial, cluster):
    import dask.dataframe as dd

    folder, _ = fleet_dir
    frames = []
    for vdir in sorted(p for p in folder.iterdir() if p.is_dir()):
        for trip in sorted(vdir.glob("*.parquet")):
            frames.append(pd.read_parquet(trip).assign(vehicle_id=vdir.name, trip_id=trip.stem))
    logs = pd.concat(frames, ignore_index=True)
    ddf = dd.from_pandas(logs.set_index("vehicle_id"), npartitions=4, sort=True).reset_index()
    par = fleet.characterise(ddf, "bmw-i3-120ah", client=cluster, **EST)
    cols = [c for c in serial.columns if c not in ("reason",)]
    pd.testing.assert_frame_equal(par[cols], serial[cols])


def test_a_killed_worker_costs_a_retry_not_the_run(fleet_dir, serial, cluster):
    pids = cluster.run(os.getpid)
    result: dict = {}

    def work():
        result["table"] = fleet.characterise(fleet_dir[0], client=cluster, progress=False, **EST)

    thread = threading.Thread(target=work)
    thread.start()
    # wait until a task is running on the first worker, then kill that worker's process
    victim = sorted(pids)[0]
    deadline = time.time() + 30
    while time.time() < deadline and not cluster.processing().get(victim):
        time.sleep(0.02)
    assert cluster.processing().get(victim), "no task reached the worker to kill"
    os.kill(pids[victim], signal.SIGKILL)
    thread.join(timeout=180)
    assert not thread.is_alive()
    pd.testing.assert_frame_equal(result["table"], serial)
    # the nanny started a new worker process in place of the killed one
    assert pids[victim] not in cluster.run(os.getpid).values()


def test_a_vehicle_that_cannot_be_estimated_is_a_row_with_its_reason(tmp_path):
    fleet.write_synthetic_fleet(tmp_path, vehicles=2, trips=4, seed=1)
    (tmp_path / "ev00001" / "trip-000.parquet").write_bytes(b"not parquet")
    for f in sorted((tmp_path / "ev00000").glob("*.parquet"))[1:]:
        f.unlink()
    rows = fleet.characterise(tmp_path, workers=0, prior=None, **EST).set_index("vehicle_id")
    assert list(rows.status) == ["refused", "refused"]
    assert "1 trip logs; at least 2" in rows.loc["ev00000", "reason"]
    assert "trip-000.parquet" in rows.loc["ev00001", "reason"]


def test_bad_fleet_folders_name_the_fault(tmp_path):
    with pytest.raises(evopt.InputError, match="no vehicle sub-folders"):
        fleet.characterise(tmp_path, workers=0)
    (tmp_path / "vehicles.csv").write_text("")
    with pytest.raises(evopt.InputError, match=r"fleet vehicles table .*vehicles.csv is empty"):
        fleet.characterise(tmp_path, workers=0)
    (tmp_path / "vehicles.csv").unlink()
    with pytest.raises(evopt.InputError, match="not a folder"):
        fleet.characterise(tmp_path / "missing", workers=0)
    with pytest.raises(evopt.InputError, match="scheduler"):
        fleet.characterise(tmp_path, scheduler="localhost")


def test_many_days_match_the_serial_run_and_are_written_partitioned(tmp_path, cluster):
    days = [fleet.synthetic_station_day(f"site-{k}", 60 + 20 * k, seed=5) for k in range(5)]
    days[2].vehicles.loc[0, "energy_kwh"] = -1.0  # one day with bad input: a row with its reason
    serial = fleet.schedule_days(days, workers=0)
    par = fleet.schedule_days(days, client=cluster, out=tmp_path / "out")
    drop = ["seconds"]
    pd.testing.assert_frame_equal(par.days.drop(columns=drop), serial.days.drop(columns=drop))
    assert list(serial.days.status) == ["ok", "ok", "refused", "ok", "ok"]
    assert "energy_kwh of vehicle 'v0'" in serial.days.reason[2]
    back = pd.read_parquet(tmp_path / "out" / "vehicles")
    assert sorted(back.station_day.astype(str).unique()) == ["site-0", "site-1", "site-3", "site-4"]
    mine = serial.vehicles.sort_values(["station_day", "vehicle_id"]).reset_index(drop=True)
    theirs = back.assign(station_day=back.station_day.astype(str)).sort_values(["station_day", "vehicle_id"])
    np.testing.assert_allclose(theirs.delivered_kwh.to_numpy(), mine.delivered_kwh.to_numpy(), atol=1e-9)
    # every day's cost equals schedule_day's on the same inputs
    one = evopt.schedule_day(days[0].station, days[0].vehicles, days[0].series, policy="offline")
    assert abs(serial.days.cost[0] - one.cost) < 1e-9
    assert (tmp_path / "out" / "days.parquet").is_file()


def test_scenario_files_as_station_days(tmp_path):
    from evopt.station.scenario_file import run_scenario, write_example

    for name in ("a", "b"):
        write_example(tmp_path / name)
    res = fleet.schedule_days(tmp_path, workers=0)
    assert list(res.days.station_day) == ["a", "b"]
    assert abs(res.days.cost[0] - run_scenario(tmp_path / "a" / "scenario.toml").cost) < 1e-9


def test_real_drives_through_the_fleet_path_give_the_direct_estimate(tmp_path):
    # the 60 bundled real BMW i3 drives (TUM, battery V x I at 10 Hz, reduced to 1 s) as one
    # vehicle's Parquet folder, its vehicle file named in vehicles.csv: the fleet row must be
    # estimate_battery_model on the same logs (the serial estimator; the real-data accuracy is
    # the validation's real-trip table)
    from evopt.estimation.battery_model import PARAMETERS, estimate_battery_model
    from evopt.io import list_trip_logs, load_trip_log
    from evopt.validation import TUM_I3_MASS_KG

    logs = [load_trip_log(name) for name in list_trip_logs()]
    folder = tmp_path / "fleet" / "tum-i3"
    folder.mkdir(parents=True)
    for log in logs:
        log.table.to_parquet(folder / f"{log.name}.parquet", index=False)
    veh = evopt.load_vehicle("bmw-i3-120ah").replace(mass_kg=TUM_I3_MASS_KG)
    veh.to_file(tmp_path / "fleet" / "i3.toml")
    pd.DataFrame({"vehicle_id": ["tum-i3"], "vehicle": ["i3.toml"]}).to_csv(tmp_path / "fleet" / "vehicles.csv",
                                                                           index=False)
    row = fleet.characterise(tmp_path / "fleet", workers=0, leave_one_out=False).iloc[0]
    direct = estimate_battery_model(logs, veh, leave_one_out=False)
    assert row.status == "ok", row.reason
    assert row.trips == len(logs) == 60 and row.windows == direct.windows
    np.testing.assert_allclose(row[list(PARAMETERS)].to_numpy(float), direct.params.reindex(PARAMETERS).to_numpy(),
                               rtol=1e-9)
    assert row["flags"] == "; ".join(f"{k}: {v}" for k, v in sorted(direct.flags.items()))
    # a real car: the road-load constant term is positive and the base load a few hundred watts
    assert row.road_load_a_n > 0 and 100 < row.base_w < 2000


@pytest.mark.parametrize("spoil, message", [
    (lambda t: t.assign(battery_power_w=t.battery_power_w.where(t.index != 5)), "battery_power_w is NaN at row 5"),
    (lambda t: t.assign(time_s=t.time_s.astype(str).where(t.index != 3, "abc")), "time_s is 'abc' at row 3"),
    (lambda t: t.assign(time_s=t.time_s.to_numpy()[::-1]), "time_s does not increase at row 1"),
])
def test_a_bad_log_refuses_its_vehicle_not_the_fleet(tmp_path, spoil, message):
    fleet.write_synthetic_fleet(tmp_path, vehicles=2, trips=4, seed=1)
    path = tmp_path / "ev00001" / "trip-000.parquet"
    spoil(pd.read_parquet(path)).to_parquet(path)
    rows = fleet.characterise(tmp_path, workers=0, prior=None, **EST).set_index("vehicle_id")
    assert rows.loc["ev00001", "status"] == "refused"
    assert rows.loc["ev00001", "reason"] == f"{path}: {message}" + (
        " (1179 then 1178 s)" if "increase" in message else ": not a finite number"), rows.loc["ev00001", "reason"]
    # the other vehicle is estimated as it is without the bad one
    alone = fleet.characterise([v for v in fleet.fleet_folders(tmp_path) if v.vehicle_id == "ev00000"], workers=0,
                               prior=None, **EST).set_index("vehicle_id")
    assert rows.loc["ev00000", "status"] == alone.loc["ev00000", "status"]
    assert rows.loc["ev00000", "sigma"] == alone.loc["ev00000", "sigma"] or rows.loc["ev00000", "status"] != "ok"
