"""A plain re-implementation of evopt.station.queue's stated rule (standalone mode), for cross-checks.

Written from the rule in the module docstring of evopt.station.queue, one vehicle at a time with Python
lists and no numpy arrays of state; it shares no code with evopt.station.queue.
"""


def reference_queue(rows, capacity_kw, dt_h, steps, order="energy", aging=0.1, backfill=False):
    """rows: dicts with id, first, last (steps), energy_kwh, max_kw. Returns id -> record."""
    veh = {r["id"]: dict(r, remaining=r["energy_kwh"], waited=0.0, start=None, finish=None, delivered=0.0,
                         charging=False) for r in rows}
    arrival_order = sorted(veh, key=lambda i: (veh[i]["first"], i))
    tie = {i: n for n, i in enumerate(arrival_order)}
    history = []
    for k in range(steps):
        present = [i for i in arrival_order
                   if veh[i]["first"] <= k < veh[i]["last"] and veh[i]["remaining"] > 1e-12]
        ask = {i: min(veh[i]["max_kw"], capacity_kw, veh[i]["remaining"] / dt_h) for i in present}

        def key(i):
            x = veh[i]
            base = {"energy": x["remaining"], "fifo": x["first"] * dt_h * 60, "deadline": x["last"] * dt_h * 60}[order]
            return (base - aging * x["waited"], tie[i])

        ranked = sorted(present, key=key)
        members = [i for i in ranked if veh[i]["charging"]]
        used = sum(ask[i] for i in members)
        for i in reversed(ranked):
            if used <= capacity_kw + 1e-9:
                break
            if i in members:
                members.remove(i)
                used -= ask[i]
        free = capacity_kw - used
        for i in ranked:
            if i in members:
                continue
            if ask[i] <= free + 1e-9:
                members.append(i)
                free -= ask[i]
            elif not backfill:
                break
        queued = [i for i in present if i not in members]
        for i in present:
            x = veh[i]
            if i in members:
                x["charging"] = True
                if x["start"] is None:
                    x["start"] = k
                x["delivered"] += ask[i] * dt_h
                x["remaining"] -= ask[i] * dt_h
                if x["remaining"] <= 1e-9:
                    x["finish"] = k + 1
                    x["charging"] = False
            else:
                x["charging"] = False
                x["waited"] += dt_h * 60
        history.append((len(queued), len(members)))
    return veh, history
