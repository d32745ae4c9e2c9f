"""scripts/collision_kinds.py sorts a trace's vehicle collisions and adds up its standstills."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "collision_kinds.py"


def _load():
    spec = importlib.util.spec_from_file_location("collision_kinds", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_kinds_sorts_collisions_and_adds_up_standstills(tmp_path, capsys):
    history = [{"t": 1.0, "speed": 3.0, "guard": "vehicle_beside", "lateral_m": 1.5}, {"t": 1.1, "speed": 3.2, "lateral_m": 1.2}]
    entries = [
        {"route": "r", "repetition": 0, "infraction": {"kind": "vehicle"}, "history": history,
         "actor": {"heading_deg": 5.0, "y_m": 2.0, "speed": 0.2, "why": "obstacle"}},  # same way, beside: a lane change while moving
        {"route": "r", "repetition": 0, "infraction": {"kind": "vehicle"}, "history": [{"t": 1.0, "speed": 0.0, "lateral_m": -0.5}],
         "actor": {"heading_deg": 179.0, "y_m": 0.5}},  # opposing, creeping
        {"route": "r", "repetition": 1, "infraction": {"kind": "timeout"}, "history": []},
        {"route": "r", "repetition": 0, "infraction": {"kind": "red_light"}, "history": [{"t": 1.0, "speed": 0.0}, {"t": 1.1, "speed": 2.0}]},
        {"route": "r", "repetition": 0, "stop": {"duration_s": 70.0, "guard_s": {"vehicle_beside": 60.0, "none": 10.0}, "lateral_m": 0.4}},
        {"route": "r", "repetition": 1, "stop": {"duration_s": 12.0, "guard_s": {"red_light": 12.0}}},
    ]
    path = tmp_path / "trace.jsonl"
    path.write_text("".join(json.dumps(e) + "\n" for e in entries))
    module = _load()
    counts = module.kinds(path)
    assert counts["vehicle"] == 2 and counts["vehicle: lane change, moving"] == 1 and counts["vehicle: beside brake"] == 1
    assert counts["vehicle: opposing"] == 1 and counts["vehicle: creeping"] == 1 and counts["timeout"] == 1
    assert counts["stood s"] == 82 and counts["stood s: vehicle_beside"] == 60 and counts["stood s: red_light"] == 12
    assert counts["stops of 60 s or more"] == 1
    assert counts["vehicle: the other stood"] == 1 and counts["vehicle: the other waited for the ego"] == 1  # the opposing car has no speed
    assert counts["red_light"] == 1 and counts["red_light: after a standstill"] == 1
    # the first traced tick of each vehicle collision (1.5 and -0.5 m) and the start of the one standstill that says (0.4 m)
    assert counts["mean lateral m: before vehicle collisions"] == 0.5 and counts["mean lateral m: at standstills"] == 0.4
    only_0 = module.kinds(path, {0})
    assert only_0["timeout"] == 0 and only_0["stood s"] == 70
    module.main([str(path), "--repetitions", "1"])
    out = capsys.readouterr().out
    assert "| stood s: red_light | 12 |" in out and "| timeout | 1 |" in out
