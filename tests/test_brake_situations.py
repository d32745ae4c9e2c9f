"""scripts/brake_situations.py sorts samples by what the expert did and reads a checkpoint's brake classifier on them."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "brake_situations.py"


def _load():
    spec = importlib.util.spec_from_file_location("brake_situations", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_samples_are_sorted_by_the_experts_decision_the_speed_and_the_light():
    situation = _load().situation
    assert situation(0.0, True, True) == "standing, red light"
    assert situation(0.2, True, False) == "standing, other stop"
    assert situation(4.0, True, True) == "moving, red light"
    assert situation(4.0, False, True) == "moving, the expert goes"
    assert situation(0.0, False, False) == "standing, the expert goes"


def test_the_shipped_student_and_teacher_are_read_on_expert_logs(quick_logs, capsys, one_torch_thread):
    _load().main([str(ROOT / "policies/checkpoints/cat_cpu.pt"), str(ROOT / "policies/checkpoints/teacher_cpu_full.pt"),
                  "--data", str(quick_logs), "--samples", "20"])
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("| situation | samples |") and "cat_cpu.pt" in table[0] and "teacher_cpu_full.pt" in table[0]
    rows = [line.split(" | ") for line in table[2:]]
    assert sum(int(row[1]) for row in rows) == 40, "every sample is in one group"
    for row in rows:
        for cell in row[2:]:
            mean, share = (float(v) for v in cell.strip(" |").split(" / "))
            assert 0.0 <= mean <= 1.0 and 0.0 <= share <= 1.0
