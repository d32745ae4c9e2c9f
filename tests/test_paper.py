"""``cat-gym paper``: the plan of a table, running what is missing once, and the written tables."""

import argparse
import json
import shutil
from pathlib import Path

import pytest

import cat_gym.benchmark.paper as paper
from cat_gym.benchmark.paper import Row

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def folders(tmp_path, monkeypatch):
    monkeypatch.setattr(paper, "CANONICAL", tmp_path / "canonical")
    monkeypatch.setattr(paper, "RUNS", tmp_path / "runs")
    (tmp_path / "canonical").mkdir()
    return tmp_path


def test_the_dry_run_lists_the_steps_left_and_the_rows_that_wait(folders, capsys):
    shutil.copyfile(ROOT / "results/canonical/expert_longest6.json", folders / "canonical/expert_longest6.json")
    assert paper.run_paper(argparse.Namespace(table="table1", dry_run=True, out=str(folders / "out"))) == 0
    text = capsys.readouterr().out
    assert "16 rows, 1 done" in text
    assert "--checkpoint policies/checkpoints/cat_cpu_dagger.pt" in text  # the DAgger student: shipped, evaluated, not trained
    assert "cat-gym train rl --out" in text
    # the teacher rows evaluate the shipped teachers (the basic one is what the LBC-like row distils): none is trained again
    assert "cat-gym train teacher" not in text
    for channels in ("basic", "history", "forecast"):
        assert f"--checkpoint policies/checkpoints/teacher_cpu_{channels}.pt" in text
    assert "cat-gym evaluate --agent teacher --suite longest6 --repetitions 3" in text
    assert "waits for" not in text  # every trainer of table 1 is built
    # the TCP-like, BC and LBC-like rows drive their shipped checkpoints
    for kind in ("tcp", "bc", "lbc"):
        assert f"cat-gym train {kind} " not in text and f"--checkpoint policies/checkpoints/{kind}_cpu.pt" in text
    # each student row trains with its ablation; the rows without safety hints distil the shipped history teacher
    assert "cat-gym train student --data data/train --val-data data/val --preset cpu --ablation no_alignment_no_coaching_no_fd" in text
    assert text.count("--teacher policies/checkpoints/teacher_cpu_history.pt") == 2 and text.count("--teacher ") == 2
    assert not (folders / "out").exists() and not (folders / "runs").exists()
    with pytest.raises(ValueError, match="unknown table"):
        paper.plan("table4")


def test_a_student_row_whose_teacher_is_not_shipped_trains_it_first(folders, monkeypatch):
    monkeypatch.setattr(paper, "SHIPPED_TEACHERS", {"basic": paper.SHIPPED_TEACHERS["basic"]})
    row = paper._student("cat_no_coaching_no_sh", "CaT w/o coaching, safety hints", 49.69)
    commands = [step.command for step in paper.row_steps(row)]
    teacher = next(i for i, c in enumerate(commands) if c.startswith("cat-gym train teacher") and "--bev-channels history" in c)
    student = next(i for i, c in enumerate(commands) if c.startswith("cat-gym train student"))
    assert teacher < student and f"--teacher {folders / 'runs' / 'teacher_history' / 'best.pt'}" in commands[student]
    assert paper._student("cat", "CaT", 58.36).teacher is None  # the full teacher is the student's default


def test_a_table_runs_its_missing_rows_once_then_writes_three_formats(folders, monkeypatch, capsys):
    monkeypatch.setattr(paper, "SUITE", "quick")
    monkeypatch.setattr(paper, "REPETITIONS", 1)
    monkeypatch.setattr(paper, "TABLES", {"table1": [Row("expert", "Expert", 72.0, "expert"), Row("route_follower", "Route follower", None,
                                                                                                   "route_follower"),
                                                     Row("tcp", "TCP-like", None, "tcp", waits="waits for cat-gym train tcp, not built yet")]})
    args = argparse.Namespace(table="table1", dry_run=False, out=str(folders / "out"))
    assert paper.run_paper(args) == 0
    for name in ("expert", "route_follower"):
        assert (folders / "canonical" / f"{name}_quick.json").is_file()
    md = (folders / "out/table1.md").read_text()
    assert "| Expert | " in md and "| 72.00 |" in md and "| Route follower | " in md
    assert "TCP-like: waits for cat-gym train tcp" in md
    follower = md.splitlines()[3]
    assert follower.split("|")[6].strip().startswith(("-", "+"))  # the paired DS difference to the expert
    assert "ds_mean" in (folders / "out/table1.csv").read_text() and r"\begin{tabular}" in (folders / "out/table1.tex").read_text()

    def no_run(argv):
        raise AssertionError(f"ran {argv} again")

    monkeypatch.setattr("cat_gym.cli.main", no_run)
    assert paper.run_paper(args) == 0


def test_the_open_loop_table_shows_ade_fde_and_collisions_of_its_rows(folders):
    for name in ("teacher_full_open_loop", "cat_open_loop"):
        shutil.copyfile(ROOT / f"results/canonical/{name}.json", folders / f"canonical/{name}.json")
    md = paper.render("table2", "markdown")
    teacher = json.loads((ROOT / "results/canonical/teacher_full_open_loop.json").read_text())["summary"]
    assert "| Method | ADE (m) | FDE (m) | Collision (%) |" in md
    assert f"| Teacher (full BEV) | {teacher['ade_m']:.2f} | {teacher['fde_m']:.2f} | {100 * teacher['collision_rate']:.2f} |" in md
    assert "| CaT |" in md and "CaT w/o feature distillation" in md  # the missing row is listed after the table


def test_the_papers_ordering_is_tested_pair_by_pair(folders, monkeypatch):
    for name in ("expert", "teacher_full", "teacher_basic"):
        shutil.copyfile(ROOT / f"results/canonical/{name}_longest6.json", folders / f"canonical/{name}_longest6.json")
    monkeypatch.setattr(paper, "TABLES", {"t": [Row("expert", "Expert", 72.0, "expert"), Row("teacher_full", "Teacher", 80.0, "teacher"),
                                                Row("teacher_basic", "Basic", 24.1, "teacher"), Row("cat", "CaT", 58.4, "cat")]})
    found = paper.orderings("t")
    assert [(o["higher"], o["lower"]) for o in found] == [("Teacher", "Expert"), ("Expert", "Basic")]  # CaT has no canonical file
    assert found[0]["paper"] == pytest.approx(8.0) and found[0]["verdict"] == "reversed" and found[0]["paired"]["n"] == 108
    assert found[1]["verdict"] == "holds" and found[1]["ours"] > 0
    md = paper.render("t", "markdown")
    assert "Teacher > Expert (paper +8.00): reversed" in md and "Expert > Basic" in md


def test_an_evaluation_is_estimated_from_a_measured_run_of_the_agent_or_of_another_camera_agent(folders):
    def write(name, agent, elapsed_s):
        (folders / "canonical" / f"{name}_longest6.json").write_text(json.dumps({"agent": agent, "repetitions": 3, "elapsed_s": elapsed_s}))

    assert paper._measured_minutes("tcp") is None
    write("teacher_full", "teacher", 840.0)
    assert paper._measured_minutes("teacher") == 14.0 and paper._measured_minutes("tcp") is None
    write("cat", "cat", 4800.0)
    assert paper._measured_minutes("cat") == 80.0 and paper._measured_minutes("tcp") == 80.0  # the camera agents drive alike
    assert paper._measured_minutes("rl_expert") is None
