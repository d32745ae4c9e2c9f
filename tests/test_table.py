"""Comparison tables from hand-made results files (``cat-gym table``)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import statistics
import warnings
from pathlib import Path

import pytest

from cat_gym.benchmark.table import (
    ResultsWarning,
    add_parser,
    collision_summary,
    collision_table,
    load_results,
    make_table,
    paired_differences,
    paired_table,
)

HEADER = "| Method | DS | RC | IS | Ped | Veh | LC | Red | OR | Dev | TO | Blk |"


def route(repetition: int, name: str, driven_m: float, rc: float, is_: float, ds: float, kinds: list[str], status: str = "completed",
          outside_lane_pct: float = 0.0) -> dict:
    """A route score record written by hand: IS and DS are computed by the caller, not by cat-gym."""
    return {
        "route": name, "town": "Town01", "weather": "ClearNoon", "repetition": repetition, "length_m": 2000.0,
        "driven_m": driven_m, "outside_lane_pct": outside_lane_pct, "rc": rc, "is": is_, "ds": ds, "status": status,
        "infractions": [{"kind": kind, "t": 1.0 + i, "x": 0.0, "y": 0.0, "actor_id": -1} for i, kind in enumerate(kinds)],
    }


# Agent "expert", 2 repetitions x 2 routes, 3.3 km driven in all.
EXPERT_ROUTES = [
    route(0, "r0", 1000.0, 100.0, 0.6 * 0.9, 54.0, ["vehicle", "outside_lane"], outside_lane_pct=10.0),
    route(0, "r1", 500.0, 50.0, 0.7 * 0.65, 22.75, ["red_light", "layout", "route_deviation"], status="route_deviation"),
    route(1, "r0", 1000.0, 100.0, 0.6 * 0.6, 36.0, ["vehicle", "vehicle"]),
    route(1, "r1", 800.0, 80.0, 0.5, 40.0, ["pedestrian", "blocked"], status="blocked"),
]
# Repetition means: DS (54 + 22.75) / 2 = 38.375 and (36 + 40) / 2 = 38; RC 75 and 90;
# IS (0.54 + 0.455) / 2 = 0.4975 and (0.36 + 0.5) / 2 = 0.43. Two values a, b have
# population std |a - b| / 2: DS 38.1875 +- 0.1875, RC 82.5 +- 7.5, IS 0.46375 +- 0.03375.
# Per km over 3.3 km: 1 of each kind (0.303) but 3 vehicle (0.909) and 0 timeout.
EXPERT_ROW = "| expert | 38.2 ± 0.2 | 82.5 ± 7.5 | 0.46 ± 0.03 | 0.30 | 0.91 | 0.30 | 0.30 | 0.30 | 0.30 | 0.00 | 0.30 |"
EXPERT_NUMBERS = {
    "DS_mean": 38.1875, "DS_std": 0.1875, "RC_mean": 82.5, "RC_std": 7.5, "IS_mean": 0.46375, "IS_std": 0.03375,
    "Ped": 1 / 3.3, "Veh": 3 / 3.3, "LC": 1 / 3.3, "Red": 1 / 3.3, "OR": 1 / 3.3, "Dev": 1 / 3.3, "TO": 0.0, "Blk": 1 / 3.3,
}

# Agent "student_v2", 2 repetitions x 2 routes, 4.75 km driven in all.
STUDENT_ROUTES = [
    route(0, "r0", 2000.0, 100.0, 1.0, 100.0, []),
    route(0, "r1", 250.0, 25.0, 1.0, 25.0, ["timeout"], status="timeout"),
    route(1, "r0", 1500.0, 75.0, 0.5, 37.5, ["pedestrian", "timeout"], status="timeout"),
    route(1, "r1", 1000.0, 100.0, 0.7, 70.0, ["red_light"]),
]
# Repetition means: DS 62.5 and 53.75, RC 62.5 and 87.5, IS 1.0 and 0.6, so DS
# 58.125 +- 4.375, RC 75 +- 12.5, IS 0.8 +- 0.2; per km over 4.75 km: Ped 1, Red 1, TO 2.
STUDENT_ROW = "| student_v2 | 58.1 ± 4.4 | 75.0 ± 12.5 | 0.80 ± 0.20 | 0.21 | 0.00 | 0.00 | 0.21 | 0.00 | 0.00 | 0.42 | 0.00 |"
STUDENT_NUMBERS = {
    "DS_mean": 58.125, "DS_std": 4.375, "RC_mean": 75.0, "RC_std": 12.5, "IS_mean": 0.8, "IS_std": 0.2,
    "Ped": 1 / 4.75, "Veh": 0.0, "LC": 0.0, "Red": 1 / 4.75, "OR": 0.0, "Dev": 0.0, "TO": 2 / 4.75, "Blk": 0.0,
}
STUDENT_SUMMARY = {
    "ds_mean": 58.125, "ds_std": 4.375, "rc_mean": 75.0, "rc_std": 12.5, "is_mean": 0.8, "is_std": 0.2, "km_driven": 4.75,
    "per_km": {"ped": 1 / 4.75, "veh": 0.0, "lc": 0.0, "red": 1 / 4.75, "or": 0.0, "dev": 0.0, "to": 2 / 4.75, "blk": 0.0},
}


def write_results(folder: Path, agent: str, routes: list[dict], summary: dict | None = None, repetitions: int = 2) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    data = {"agent": agent, "suite": "quick", "repetitions": repetitions, "routes": routes}
    if summary is not None:
        data["summary"] = summary
    path = folder / "results.json"
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def two_agents(tmp_path: Path) -> list[Path]:
    stale = dict(STUDENT_SUMMARY, ds_mean=99.0)  # the expert's file carries a stale summary
    return [
        write_results(tmp_path / "expert", "expert", EXPERT_ROUTES, stale),
        write_results(tmp_path / "student", "student_v2", STUDENT_ROUTES, STUDENT_SUMMARY),
    ]


def load_quietly(paths: list[Path]) -> list[dict]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResultsWarning)
        return [load_results(path) for path in paths]


def test_markdown_rows_have_the_hand_computed_numbers(two_agents: list[Path]) -> None:
    lines = make_table(load_quietly(two_agents), "markdown").splitlines()
    assert lines[0] == HEADER
    assert lines[1].startswith("|:---|---:|")
    assert lines[2:] == [EXPERT_ROW, STUDENT_ROW]


def test_rows_follow_the_given_order_and_labels(two_agents: list[Path]) -> None:
    results = load_quietly(two_agents[::-1])
    lines = make_table(results, "markdown", labels=["CaT (ours)", "Roach"]).splitlines()
    assert lines[2] == STUDENT_ROW.replace("student_v2", "CaT (ours)")
    assert lines[3] == EXPERT_ROW.replace("expert", "Roach")


def test_stale_summary_warns_and_is_replaced(two_agents: list[Path]) -> None:
    with pytest.warns(ResultsWarning, match=r"expert.*ds_mean"):
        expert = load_results(two_agents[0])
    assert expert["summary"]["ds_mean"] == pytest.approx(38.1875)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResultsWarning)  # a summary that agrees is accepted silently
        student = load_results(two_agents[1].parent)  # a folder holding results.json
    assert student["summary"]["per_km"]["to"] == pytest.approx(2 / 4.75)


def test_csv_parses_and_holds_the_same_numbers(two_agents: list[Path]) -> None:
    rows = list(csv.DictReader(io.StringIO(make_table(load_quietly(two_agents), "csv"))))
    assert [row["Method"] for row in rows] == ["expert", "student_v2"]
    assert list(rows[0]) == ["Method", "DS_mean", "DS_std", "RC_mean", "RC_std", "IS_mean", "IS_std", *HEADER.split(" | ")[4:-1], "Blk"]
    for row, expected in zip(rows, (EXPERT_NUMBERS, STUDENT_NUMBERS)):
        assert {key: float(row[key]) for key in expected} == pytest.approx(expected)


def test_latex_is_a_tabular_with_pm_and_escaped_underscores(two_agents: list[Path]) -> None:
    table = make_table(load_quietly(two_agents), "latex")
    assert "\\begin{tabular}{lrrrrrrrrrrr}" in table and "\\end{tabular}" in table
    assert "Method & DS & RC & IS & Ped & Veh & LC & Red & OR & Dev & TO & Blk \\\\" in table
    assert "student\\_v2 & 58.1 $\\pm$ 4.4 & 75.0 $\\pm$ 12.5 & 0.80 $\\pm$ 0.20 & 0.21 &" in table
    assert "student_v2" not in table


def test_one_repetition_has_std_zero(tmp_path: Path) -> None:
    path = write_results(tmp_path, "single", STUDENT_ROUTES[:2], repetitions=1)
    # (100 + 25) / 2 = 62.5 for DS and RC, IS 1; 1 timeout over 2.25 km = 0.444.
    row = make_table([load_results(path)], "markdown").splitlines()[2]
    assert row == "| single | 62.5 ± 0.0 | 62.5 ± 0.0 | 1.00 ± 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 0.00 | 0.44 | 0.00 |"


def test_fewer_repetitions_than_declared_warns(tmp_path: Path) -> None:
    path = write_results(tmp_path, "partial", STUDENT_ROUTES[:2], repetitions=2)
    with pytest.warns(ResultsWarning, match="1 repetition"):
        load_results(path)


def bad_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "results.json"
    path.write_text(text)
    return path


def without(key: str) -> str:
    data = {"agent": "a", "suite": "quick", "repetitions": 1, "routes": STUDENT_ROUTES[:1]}
    del data[key]
    return json.dumps(data)


def with_route(**changes: object) -> str:
    record = dict(STUDENT_ROUTES[0], **changes)
    record = {key: value for key, value in record.items() if value is not None}
    return json.dumps({"agent": "a", "suite": "quick", "repetitions": 1, "routes": [record]})


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "expected a JSON object"),
        (without("routes"), "missing key 'routes'"),
        (without("agent"), "missing key 'agent'"),
        (json.dumps({"agent": "a", "suite": "quick", "repetitions": 1, "routes": []}), "non-empty list"),
        (json.dumps({"agent": "a", "suite": "quick", "repetitions": "two", "routes": STUDENT_ROUTES}), "'repetitions' must be"),
        (with_route(ds=None), r"routes\[0\]: missing key 'ds'"),
        (with_route(driven_m="far"), r"routes\[0\]: 'driven_m' must be a number"),
        (with_route(infractions=[{"kind": "speeding"}]), "kind 'speeding'"),
    ],
)
def test_bad_results_files_raise_naming_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = bad_file(tmp_path, text)
    with pytest.raises(ValueError, match=message) as error:
        load_results(path)
    assert str(path) in str(error.value)


def test_missing_file_or_folder_without_results(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no such results file"):
        load_results(tmp_path / "nope.json")
    with pytest.raises(ValueError, match="folder holds no results.json"):
        load_results(tmp_path)


def test_make_table_rejects_unknown_format_and_label_count(two_agents: list[Path]) -> None:
    results = load_quietly(two_agents)
    with pytest.raises(ValueError, match="unknown table format 'html'"):
        make_table(results, "html")
    with pytest.raises(ValueError, match="1 label"):
        make_table(results, "markdown", labels=["only one"])


def table_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cat-gym")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser


def run_cli(argv: list[str]) -> int:
    args = table_parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResultsWarning)
        return args.func(args)


def test_cli_prints_markdown_by_default(two_agents: list[Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert run_cli(["table", *map(str, two_agents)]) == 0
    assert capsys.readouterr().out.splitlines()[2:] == [EXPERT_ROW, STUDENT_ROW]


def test_cli_format_all_writes_three_files(two_agents: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "tables"
    assert run_cli(["table", *map(str, two_agents), "--format", "all", "--out", str(out), "--labels", "A", "B"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["table.csv", "table.md", "table.tex"]
    assert (out / "table.md").read_text().splitlines()[2] == EXPERT_ROW.replace("expert", "A")
    assert "B & 58.1 $\\pm$ 4.4" in (out / "table.tex").read_text()
    assert next(csv.DictReader(io.StringIO((out / "table.csv").read_text())))["Method"] == "A"


def test_cli_single_format_to_file_and_errors(two_agents: list[Path], tmp_path: Path) -> None:
    target = tmp_path / "deep" / "cmp.csv"
    assert run_cli(["table", str(two_agents[1]), "--format", "csv", "--out", str(target)]) == 0
    assert float(next(csv.DictReader(io.StringIO(target.read_text())))["DS_std"]) == pytest.approx(4.375)
    with pytest.raises(ValueError, match="--out DIR"):
        run_cli(["table", str(two_agents[1]), "--format", "all"])
    with pytest.raises(ValueError, match="is a file"):
        run_cli(["table", str(two_agents[1]), "--format", "all", "--out", str(target)])
    with pytest.raises(ValueError, match="2 label"):
        run_cli(["table", str(two_agents[1]), "--labels", "A", "B"])


# Student - expert DS, drive by drive: repetition 0: r0 100 - 54 = 46, r1 25 - 22.75 = 2.25
# (mean 24.125, standard error |46 - 2.25| / 2 = 21.875); repetition 1: r0 37.5 - 36 = 1.5,
# r1 70 - 40 = 30 (15.75 +- 14.25); all four: mean 19.9375, sample std 21.858 / sqrt 4.
PAIRED_ALL_SE = statistics.stdev([46.0, 2.25, 1.5, 30.0]) / 2.0


def test_paired_differences_have_the_hand_computed_numbers(two_agents: list[Path]) -> None:
    expert, student = load_quietly(two_agents)
    diff = paired_differences(expert, student)
    assert diff["repetitions"][0] == pytest.approx({"mean": 24.125, "se": 21.875, "n": 2})
    assert diff["repetitions"][1] == pytest.approx({"mean": 15.75, "se": 14.25, "n": 2})
    assert diff["all"] == pytest.approx({"mean": 19.9375, "se": PAIRED_ALL_SE, "n": 4})
    assert paired_differences(student, expert)["all"]["mean"] == pytest.approx(-19.9375)
    assert paired_differences(expert, expert)["all"] == pytest.approx({"mean": 0.0, "se": 0.0, "n": 4})


def test_paired_differences_use_only_the_drives_both_ran(two_agents: list[Path], tmp_path: Path) -> None:
    expert = load_quietly(two_agents)[0]
    extra = [*STUDENT_ROUTES[:3], route(2, "r0", 2000.0, 100.0, 1.0, 100.0, [])]  # r1 of rep 1 missing, a rep 2 added
    student = load_quietly([write_results(tmp_path / "partial", "student_v2", extra, repetitions=3)])[0]
    diff = paired_differences(expert, student)
    assert sorted(diff["repetitions"]) == [0, 1]
    assert diff["repetitions"][1] == pytest.approx({"mean": 1.5, "se": 0.0, "n": 1})
    assert diff["all"]["n"] == 3


def test_paired_table_in_three_formats_and_its_errors(two_agents: list[Path], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert run_cli(["table", *map(str, two_agents), "--paired", "--labels", "E", "S"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("DS against E, drive by drive")
    assert lines[2] == "| Method | rep 0 | rep 1 | all |"
    assert lines[4] == f"| S | +24.1 ± 21.9 (2) | +15.8 ± 14.2 (2) | +19.9 ± {PAIRED_ALL_SE:.1f} (4) |"
    results = load_quietly(two_agents)
    row = next(csv.DictReader(io.StringIO(paired_table(results, "csv"))))
    assert (row["Method"], row["Baseline"]) == ("student_v2", "expert")
    assert float(row["dDS_all_mean"]) == pytest.approx(19.9375) and int(row["dDS_rep0_n"]) == 2
    assert "student\\_v2 & +24.1 $\\pm$ 21.9 (2)" in paired_table(results, "latex")
    with pytest.raises(ValueError, match="at least two"):
        paired_table(results[:1])
    other_suite = dict(results[1], suite="longest6")
    with pytest.raises(ValueError, match="suite"):
        paired_table([results[0], other_suite])
    elsewhere = dict(results[1], routes=[dict(r, route="x" + r["route"]) for r in results[1]["routes"]])
    with pytest.raises(ValueError, match="no drive"):
        paired_table([results[0], elsewhere])


def test_collisions_count_the_same_vehicle_again_and_quick_repeats(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def hit(t: float, actor: int) -> dict:
        return {"kind": "vehicle", "t": t, "x": 0.0, "y": 0.0, "actor_id": actor}

    first = route(0, "r0", 1500.0, 100.0, 0.1, 10.0, [])
    # vehicles 7, 7 again 4 s later, then 9 after 30 s; a pedestrian between them does not count
    first["infractions"] = [hit(10.0, 7), hit(14.0, 7), {"kind": "pedestrian", "t": 20.0, "x": 0.0, "y": 0.0, "actor_id": 100}, hit(44.0, 9)]
    second = route(1, "r0", 500.0, 100.0, 0.6, 60.0, [])
    second["infractions"] = [hit(5.0, 7)]  # car 7 of another drive is a first hit
    summary = collision_summary({"routes": [first, second]})
    # 4 collisions on 2 km; 1 of them a car already hit on its drive; gaps 4 s and 30 s (one under 10 s)
    assert summary == {"collisions": 4, "per_km": 2.0, "same_actor": 0.25, "quick_repeat": 0.5, "median_gap_s": 17.0}
    assert collision_summary({"routes": [route(0, "r0", 1000.0, 100.0, 1.0, 100.0, ["red_light"])]}) == {
        "collisions": 0, "per_km": 0.0, "same_actor": None, "quick_repeat": None, "median_gap_s": None}
    folder = write_results(tmp_path, "cat", [first, second], repetitions=2)
    assert run_cli(["table", str(folder), "--collisions", "--labels", "CaT"]) == 0
    assert capsys.readouterr().out.splitlines()[2] == "| CaT | 4 | 2.00 | 25 % | 50 % | 17.0 |"
    rows = list(csv.DictReader(io.StringIO(collision_table([load_results(folder)], "csv"))))
    assert float(rows[0]["same_vehicle_share"]) == 0.25 and float(rows[0]["median_gap_s"]) == 17.0
    assert "25\\%" in collision_table([load_results(folder)], "latex")
    with pytest.raises(ValueError, match="two different tables"):
        run_cli(["table", str(folder), str(folder), "--collisions", "--paired"])
