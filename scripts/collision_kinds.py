"""Count the infractions of ``cat-gym evaluate --trace`` runs by kind, and the vehicle
collisions by the situation they happened in, one column per trace file.

    python scripts/collision_kinds.py A/trace.jsonl B/trace.jsonl [--repetitions 0,1]

Vehicle collisions (``actor`` in the ego frame: x forward, y left; heading relative to
the ego's) are sorted into:

* ``lane change``: the other vehicle heads the same way (within 45 degrees) and its
  centre lies more than 1.4 m to the side; ``moving`` when the ego drove at ``SLOW_MPS`` or
  more all the traced seconds before, ``after a standstill`` otherwise;
* ``opposing``: it heads more than 135 degrees against the ego;
* ``crossing``: 45-135 degrees;
* ``same way, ahead or behind``: the rest.

``creeping``: the ego never drove faster than 1.6 m/s in the traced seconds (the creep
rule's 1 m/s, and the first metres after a stop); ``beside brake``: the teacher's guard
said ``vehicle_beside`` at least once in them; ``the other stood``: the other vehicle moved
slower than ``SLOW_MPS``; ``the other waited for the ego``: the traffic gave it the reason
``obstacle`` (an ego in its way). ``red_light: after a standstill``: the ego stood (under
``SLOW_MPS``) in the traced seconds before it crossed.

Traces that log standstills (10 s or more) add where the time went:
``stood s`` the seconds stood in them, ``stood s: <reason>`` the part under each of the
agent's guard reasons (``none``: without one), and ``stops of 60 s or more`` their count.

Where the ego drove across its lane: ``mean lateral m: before vehicle collisions``, the
mean offset from the route (left positive) at the first traced tick of each vehicle
collision (the trace's seconds before it), and ``mean lateral m: at standstills``, where
each standstill began. A lane-centred driver keeps both near 0.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

SLOW_MPS = 0.5
"""Slower than this (m/s), a vehicle counts as standing here: the ego in the seconds before an infraction, the other
vehicle at the collision. Coarser than the trace's own standstill threshold (``cat_gym.benchmark.trace.STOP_MPS``,
0.1 m/s, the blocked criterion's), so that the last metres of a stop count as standing too."""


def kinds(path: Path, repetitions: set[int] | None = None) -> collections.Counter:
    """The counts of one trace file (only the given repetitions, if any), and its mean lateral offsets."""
    counts: collections.Counter = collections.Counter()
    offsets: dict[str, list[float]] = {"before vehicle collisions": [], "at standstills": []}
    with open(path) as lines:
        for line in lines:
            entry = json.loads(line)
            if repetitions is not None and int(entry["repetition"]) not in repetitions:
                continue
            if "stop" in entry:
                stop = entry["stop"]
                if "lateral_m" in stop:
                    offsets["at standstills"].append(float(stop["lateral_m"]))
                counts["stood s"] += round(float(stop["duration_s"]))
                for reason, seconds in stop["guard_s"].items():
                    counts[f"stood s: {reason}"] += round(float(seconds))
                counts["stops of 60 s or more"] += float(stop["duration_s"]) >= 60.0
                continue
            kind = entry["infraction"]["kind"]
            counts[kind] += 1
            if kind == "red_light" and entry["history"] and min(tick["speed"] for tick in entry["history"]) < SLOW_MPS:
                counts["red_light: after a standstill"] += 1
            if kind != "vehicle":
                continue
            actor, history = entry.get("actor") or {}, entry["history"]
            if history and "lateral_m" in history[0]:
                offsets["before vehicle collisions"].append(float(history[0]["lateral_m"]))
            relative = (float(actor.get("heading_deg", 0.0)) + 180.0) % 360.0 - 180.0
            speeds = [tick["speed"] for tick in history]
            if abs(relative) < 45.0 and abs(float(actor.get("y_m", 0.0))) > 1.4:
                counts["vehicle: lane change"] += 1
                counts["vehicle: lane change, moving" if min(speeds) >= SLOW_MPS else "vehicle: lane change, after a standstill"] += 1
            elif abs(relative) > 135.0:
                counts["vehicle: opposing"] += 1
            elif abs(relative) > 45.0:
                counts["vehicle: crossing"] += 1
            else:
                counts["vehicle: same way, ahead or behind"] += 1
            if max(speeds) < 1.6:
                counts["vehicle: creeping"] += 1
            if float(actor.get("speed", 1.0)) < SLOW_MPS:
                counts["vehicle: the other stood"] += 1
            if actor.get("why") == "obstacle":
                counts["vehicle: the other waited for the ego"] += 1
            if any(tick.get("guard") == "vehicle_beside" for tick in history):
                counts["vehicle: beside brake"] += 1
    for where, values in offsets.items():
        if values:
            counts[f"mean lateral m: {where}"] = round(sum(values) / len(values), 2)
    return counts


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("traces", nargs="+", type=Path, help="trace.jsonl files")
    parser.add_argument("--repetitions", help="only these repetitions, e.g. 0,1")
    args = parser.parse_args(argv)
    repetitions = None if args.repetitions is None else {int(r) for r in args.repetitions.split(",")}
    columns = [kinds(path, repetitions) for path in args.traces]
    names = sorted(set().union(*columns))
    print("| kind | " + " | ".join(str(path) for path in args.traces) + " |")
    print("|:---|" + "---:|" * len(columns))
    for name in names:
        print(f"| {name} | " + " | ".join(str(column.get(name, 0)) for column in columns) + " |")


if __name__ == "__main__":
    main()
