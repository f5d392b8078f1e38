"""Fit evopt's general drivetrain defaults across the data, and say what each is fitted on.

Prints, from the bundled data only:
  1. the "chain" defaults (eta_traction, eta_regen, bench standby draw) fitted by non-negative least
     squares on every unflagged row of the bundled US EPA Test Car List (both cycles, all eras) and the
     same fit leaving each make out (the spread of the coefficients and the errors on unseen makes);
  2. what other loss terms gain on unseen makes (copper ~ F^2, iron ~ v^2, drive standby ~ t moving,
     each scaled by the motor rating or not): tried in the same fit, left out when they gain nothing;
  3. UNFITTED_SPREAD, the interval of a car with no logs;
  4. the HVAC law with no base load in the comfort band, from the logged HVAC power of the bundled
     BMW i3 drives.
Run: python tools/fit_population_defaults.py
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import nnls

from evopt.io import list_trip_logs, load_trip_log
from evopt.vehicles import population as P
from evopt.vehicles.cycles import load_cycle
from evopt.vehicles.drivetrain import simulate_arrays, trip_arrays
from evopt.vehicles.vehicle import SHARED_DEFAULTS


def chain_fit() -> pd.DataFrame:
    feats = P.population_features()
    coef = P.fit_chain(feats)
    print("1. chain defaults over", len(feats), "unflagged EPA rows of", feats.make.nunique(), "makes:")
    for k, v in coef.items():
        print(f"   {k} = {v:.4f}   (SHARED_DEFAULTS: {SHARED_DEFAULTS[k]:.4f})")
    cv = P.leave_one_make_out(feats)
    for k in coef:
        per_make = cv.groupby("make")[k].first()
        print(f"   leaving one make out: {k} {per_make.min():.4f} .. {per_make.max():.4f}")
    for cycle, g in cv.groupby("cycle"):
        e = 100 * g.rel_error
        print(f"   unseen makes, {cycle}: mean |error| {e.abs().mean():.2f} %, median {e.median():+.2f} %, "
              f"within 5 % {100 * (e.abs() <= 5).mean():.1f} %")
    return cv


def extra_terms() -> None:
    """Loss terms beyond the chain, tried on unseen makes (leave one make out)."""
    table = P.epa_population()
    cycles = {c: trip_arrays(load_cycle(c)) for c in P.CYCLES}
    rows = []
    for _, r in table.iterrows():
        veh = P.population_vehicle(r).replace(drivetrain_losses="chain", eta_traction=1.0, eta_regen=1.0, aux_power_w=0.0)
        a = simulate_arrays(veh, *cycles[r.cycle]).arrays
        v = a["speed_mps"]
        vb = np.r_[0.0, 0.5 * (v[1:] + v[:-1])]
        moving = vb > 0.1
        dt = a["dt_s"]
        kw = veh.motor_max_power_w / 1e3
        rows.append({"F2": np.sum(a["wheel_force_n"] ** 2 * moving * dt), "v2": np.sum(vb ** 2 * dt),
                     "t_moving": np.sum(moving * dt), "kw": kw})
    x = pd.DataFrame(rows)
    feats = P.population_features()
    base = np.column_stack([feats.traction_j, -feats.recoverable_j, feats.duration_s])
    y = feats.wall_j.to_numpy() * SHARED_DEFAULTS["charger_efficiency"]
    trials = {"chain": base,
              "+ copper (F^2)": np.column_stack([base, x.F2]),
              "+ copper / rating": np.column_stack([base, x.F2 / x.kw]),
              "+ iron (v^2)": np.column_stack([base, x.v2]),
              "+ iron x rating": np.column_stack([base, x.v2 * x.kw]),
              "+ drive standby (t moving)": np.column_stack([base, x.t_moving]),
              "+ standby x rating^0.5": np.column_stack([base, x.t_moving * np.sqrt(x.kw)])}
    # the motor kind (an induction motor has no magnets: other part-load losses) and the era, as published
    kind = feats.fe_vehicle.fillna("").str.contains("Induct|Async|Asynch|3-Phase", case=False).to_numpy(float)
    early = (feats.model_year < 2016).to_numpy(float)
    trials["+ induction motor (traction, standby)"] = np.column_stack([base, feats.traction_j * kind, x.t_moving * kind])
    trials["+ era before 2016 (traction)"] = np.column_stack([base, feats.traction_j * early])
    print("2. other loss terms, errors on unseen makes (leave one make out):")
    for name, X in trials.items():
        Xn = X / y[:, None]
        pred = np.empty(len(y))
        for make in feats.make.unique():
            held = (feats.make == make).to_numpy()
            theta, _ = nnls(Xn[~held], np.ones((~held).sum()))
            pred[held] = X[held] @ theta
        e = 100 * (pred / y - 1)
        u = (feats.cycle == "udds").to_numpy()
        print(f"   {name:28s} UDDS {np.abs(e[u]).mean():5.2f} %  HWFET {np.abs(e[~u]).mean():5.2f} %  "
              f"within 5 %: {100 * (np.abs(e) <= 5).mean():.1f} %")


def hvac_law() -> None:
    amb, hvac_w, dur = [], [], []
    for name in list_trip_logs():
        t = load_trip_log(name).table
        dt = np.diff(t.time_s.to_numpy(float))
        hvac_j = float(np.sum(t.hvac_power_w.to_numpy(float)[1:] * dt))
        energy_j = float(np.sum(t.battery_power_w.to_numpy(float)[1:] * dt))
        if hvac_j >= energy_j:  # a broken HVAC channel (TripA06)
            continue
        amb.append(t.ambient_c.mean())
        hvac_w.append(hvac_j / dt.sum())
        dur.append(dt.sum())
    amb, hvac_w, w = np.array(amb), np.array(hvac_w), np.sqrt(np.array(dur))
    lo, hi = SHARED_DEFAULTS["hvac_heat_below_c"], SHARED_DEFAULTS["hvac_cool_above_c"]
    X = np.column_stack([np.maximum(lo - amb, 0), np.maximum(amb - hi, 0)])
    theta, _ = nnls(X * w[:, None], hvac_w * w)
    band = (amb >= lo) & (amb <= hi)
    print(f"4. HVAC law, zero in {lo:g}-{hi:g} degC, over {len(amb)} real i3 drives (duration-weighted NNLS):")
    print(f"   heating {theta[0]:.1f} W/K below {lo:g} degC, cooling {theta[1]:.1f} W/K above {hi:g} degC "
          f"(SHARED_DEFAULTS {SHARED_DEFAULTS['hvac_heating_w_per_k']}, {SHARED_DEFAULTS['hvac_cooling_w_per_k']}); "
          f"{band.sum()} drives inside the band drew a median {np.median(hvac_w[band]):.0f} W of HVAC "
          "(fans, dehumidifying: the drivers' choice, which no ambient law can tell)")


if __name__ == "__main__":
    cv = chain_fit()
    extra_terms()
    print("3. UNFITTED_SPREAD =", {k: round(v, 4) for k, v in P.unfitted_spread(cv).items()})
    print(f"   a car's UDDS and HWFET errors correlate {P.cycle_error_correlation(cv):.2f} across configurations: "
          "the spread is the cars' own efficiency")
    hvac_law()
