"""Comparison tables of evaluation results, in the layout of CaT's Table 1.

One row per ``results.json`` (DESIGN section 6) with the columns Method, DS, RC, IS
(each ``mean ± std`` over repetitions) and the infractions per km Ped, Veh, LC, Red,
OR, Dev, TO, Blk. The summary of each results file is recomputed from its route
score records with ``cat_gym.criteria.scoring.summarize``, so a table never shows a
stale summary; a stored summary that disagrees raises a ``ResultsWarning``.

Formats: ``markdown`` (a GitHub pipe table), ``csv`` (a header row and full-precision
numbers with separate ``*_mean`` and ``*_std`` columns, for pandas) and ``latex`` (a
``tabular``).

Open-loop results (``"mode": "open_loop"``, from ``cat-gym evaluate --open-loop``,
``cat_gym.benchmark.open_loop``) make the table of CaT's Table 3 instead: Method,
ADE (m), FDE (m) and Collision (%: the share of samples whose predicted trajectory
meets a logged actor), the summary recomputed from the per-log rows. One table
holds results of one kind: closed-loop and open-loop results are not mixed.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cat_gym.criteria.infraction import INFRACTION_KINDS
from cat_gym.criteria.scoring import PER_KM_KEYS, summarize

TABLE_FORMATS: tuple[str, ...] = ("markdown", "csv", "latex")
"""Formats ``make_table`` writes."""

FILE_SUFFIX: dict[str, str] = {"markdown": ".md", "csv": ".csv", "latex": ".tex"}
"""File suffix of each table format."""

RESULTS_FILE = "results.json"
"""Name of the results file inside an evaluation folder."""

SCORE_COLUMNS: tuple[tuple[str, str, int], ...] = (("DS", "ds", 1), ("RC", "rc", 1), ("IS", "is", 2))
"""(column title, summary key prefix, decimals) of the ``mean ± std`` columns."""

PER_KM_TITLES: dict[str, str] = {
    "ped": "Ped",
    "veh": "Veh",
    "lc": "LC",
    "red": "Red",
    "or": "OR",
    "dev": "Dev",
    "to": "TO",
    "blk": "Blk",
}
"""Column title of each summary ``per_km`` key."""

PER_KM_DECIMALS = 2
"""Decimals of the infractions-per-km columns."""

OPEN_LOOP_MODE = "open_loop"
"""``"mode"`` of open-loop results files."""

OPEN_LOOP_KEYS: tuple[str, ...] = ("ade_m", "fde_m", "collision_rate", "expert_collision_rate")
"""Metrics of each per-log row (and of the summary) of open-loop results; rates in [0, 1]."""

OPEN_LOOP_COLUMNS: tuple[tuple[str, str, float, int], ...] = (("ADE (m)", "ade_m", 1.0, 2), ("FDE (m)", "fde_m", 1.0, 2),
                                                              ("Collision (%)", "collision_rate", 100.0, 2))
"""(column title, summary key, display scale, decimals) of the open-loop table: metres, metres, percent."""

_REQUIRED_KEYS: tuple[str, ...] = ("agent", "suite", "repetitions", "routes")
_OPEN_LOOP_REQUIRED_KEYS: tuple[str, ...] = ("agent", "mode", "logs")
_ROUTE_NUMBER_KEYS: tuple[str, ...] = ("repetition", "driven_m", "rc", "is", "ds")
_LATEX_SPECIAL: dict[str, str] = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


class InvalidResultsError(ValueError):
    """A results file, or results dict, that does not hold DESIGN section 6 results; the message names the file and the key."""


class ResultsWarning(UserWarning):
    """A results file is readable but not consistent (a stale summary, missing repetitions)."""


def is_open_loop(data: Any) -> bool:
    """Whether a results dict holds open-loop results (``"mode": "open_loop"``)."""
    return isinstance(data, Mapping) and data.get("mode") == OPEN_LOOP_MODE


def summarize_open_loop(logs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The summary of open-loop results from their per-log rows: ``samples`` and the
    sample-weighted mean of each of ``OPEN_LOOP_KEYS`` (the mean over all samples)."""
    total = int(sum(int(row["samples"]) for row in logs))
    summary: dict[str, Any] = {"samples": total}
    for key in OPEN_LOOP_KEYS:
        summary[key] = float(sum(float(row[key]) * int(row["samples"]) for row in logs) / total) if total else math.nan
    return summary


def _check_open_loop(data: Mapping[str, Any], source: str) -> None:
    for key in _OPEN_LOOP_REQUIRED_KEYS:
        if key not in data:
            raise InvalidResultsError(f"{source}: missing key {key!r} (open-loop results need {list(_OPEN_LOOP_REQUIRED_KEYS)})")
    logs = data["logs"]
    if not isinstance(logs, list) or len(logs) == 0:
        raise InvalidResultsError(f"{source}: 'logs' must be a non-empty list of per-log rows")
    for index, row in enumerate(logs):
        where = f"{source}: logs[{index}]"
        if not isinstance(row, Mapping):
            raise InvalidResultsError(f"{where} is not a per-log row (a JSON object)")
        for key in ("samples", *OPEN_LOOP_KEYS):
            value = row.get(key)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InvalidResultsError(f"{where}: {key!r} must be a number, got {value!r}")
        if row["samples"] < 1:
            raise InvalidResultsError(f"{where}: 'samples' must be at least 1, got {row['samples']!r}")


def _check_results(data: Any, source: str) -> None:
    """Raise ``InvalidResultsError`` naming ``source`` and the key when ``data`` is not a usable results dict."""
    if is_open_loop(data):
        _check_open_loop(data, source)
        return
    if not isinstance(data, Mapping):
        raise InvalidResultsError(f"{source}: expected a JSON object with keys {list(_REQUIRED_KEYS)}, got {type(data).__name__}")
    for key in _REQUIRED_KEYS:
        if key not in data:
            raise InvalidResultsError(f"{source}: missing key {key!r} (a results file needs {list(_REQUIRED_KEYS)})")
    repetitions = data["repetitions"]
    if isinstance(repetitions, bool) or not isinstance(repetitions, int) or repetitions < 1:
        raise InvalidResultsError(f"{source}: 'repetitions' must be a positive integer, got {repetitions!r}")
    routes = data["routes"]
    if not isinstance(routes, list) or len(routes) == 0:
        raise InvalidResultsError(f"{source}: 'routes' must be a non-empty list of route score records")
    for index, route in enumerate(routes):
        where = f"{source}: routes[{index}]"
        if not isinstance(route, Mapping):
            raise InvalidResultsError(f"{where} is not a route score record (a JSON object)")
        for key in (*_ROUTE_NUMBER_KEYS, "infractions"):
            if key not in route:
                raise InvalidResultsError(f"{where}: missing key {key!r}")
        for key in _ROUTE_NUMBER_KEYS:
            value = route[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InvalidResultsError(f"{where}: {key!r} must be a number, got {value!r}")
        if not isinstance(route["infractions"], list):
            raise InvalidResultsError(f"{where}: 'infractions' must be a list")
        for number, infraction in enumerate(route["infractions"]):
            kind = infraction.get("kind") if isinstance(infraction, Mapping) else None
            if kind not in INFRACTION_KINDS:
                raise InvalidResultsError(f"{where}: infractions[{number}] has kind {kind!r}; expected one of {INFRACTION_KINDS}")


def _summary_differences(stored: Any, recomputed: Mapping[str, Any]) -> list[str]:
    """Keys of ``recomputed`` (``per_km.<key>`` for rates) that ``stored`` lacks or disagrees on."""
    if not isinstance(stored, Mapping):
        return ["summary"]
    pairs: list[tuple[str, Any, float]] = [(key, stored.get(key), value) for key, value in recomputed.items() if key != "per_km"]
    stored_per_km = stored.get("per_km") if isinstance(stored.get("per_km"), Mapping) else {}
    pairs += [(f"per_km.{key}", stored_per_km.get(key), value) for key, value in recomputed["per_km"].items()]
    differences = []
    for key, old, new in pairs:
        if isinstance(old, bool) or not isinstance(old, (int, float)) or not math.isclose(old, new, rel_tol=1e-9, abs_tol=1e-9):
            differences.append(key)
    return differences


def load_results(path: str | Path) -> dict[str, Any]:
    """Read an evaluation's ``results.json`` and recompute its summary.

    Args:
        path: a ``results.json`` file, or a folder holding one.

    Returns:
        The file's content (``{"agent", "suite", "repetitions", "routes", ...}``) with
        ``"summary"`` replaced by ``summarize(routes)``.

    Raises:
        InvalidResultsError: (a ``ValueError``) for a missing file, a file that is
        not JSON, or a missing or malformed key; the message names the file and
        the key.

    Warns:
        ResultsWarning: when the stored summary disagrees with the recomputed one, or
        the routes hold a different number of repetitions than ``"repetitions"`` says.
    """
    path = Path(path)
    if path.is_dir():
        if not (path / RESULTS_FILE).is_file():
            raise InvalidResultsError(f"{path}: folder holds no {RESULTS_FILE}")
        path = path / RESULTS_FILE
    if not path.is_file():
        raise InvalidResultsError(f"{path}: no such results file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InvalidResultsError(f"{path}: not valid JSON ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise InvalidResultsError(f"{path}: not a UTF-8 text file ({exc})") from exc
    _check_results(data, str(path))
    results = dict(data)
    if is_open_loop(data):
        summary = summarize_open_loop(results["logs"])
        stored = data.get("summary")
        stale = not isinstance(stored, Mapping) or any(
            not isinstance(stored.get(key), (int, float)) or not math.isclose(stored[key], summary[key], rel_tol=1e-9, abs_tol=1e-9)
            for key in OPEN_LOOP_KEYS)
        if "summary" in data and stale:
            warnings.warn(f"{path}: stored summary disagrees with the per-log rows; using the recomputed summary", ResultsWarning, stacklevel=2)
        results["summary"] = summary
        return results
    summary = summarize(results["routes"])
    if "summary" in data:
        differences = _summary_differences(data["summary"], summary)
        if differences:
            warnings.warn(
                f"{path}: stored summary disagrees with the route records on {', '.join(differences)}; using the recomputed summary",
                ResultsWarning,
                stacklevel=2,
            )
    repetitions_found = len({int(route["repetition"]) for route in results["routes"]})
    if repetitions_found != results["repetitions"]:
        warnings.warn(
            f"{path}: 'repetitions' is {results['repetitions']!r} but the routes hold {repetitions_found} repetition(s); "
            "std is over the repetitions found",
            ResultsWarning,
            stacklevel=2,
        )
    results["summary"] = summary
    return results


def _check_format(fmt: str) -> None:
    if fmt not in TABLE_FORMATS:
        raise ValueError(f"unknown table format {fmt!r}; expected one of {TABLE_FORMATS}")


def _row_names(results: Sequence[Mapping[str, Any]], labels: Sequence[str] | None) -> list[str]:
    """The Method of each row: its label, or its result's ``"agent"``; ValueError for a label count that differs from the
    number of results."""
    if labels is not None and len(labels) != len(results):
        raise ValueError(f"got {len(labels)} label(s) for {len(results)} results")
    return [str(labels[i]) if labels is not None else str(result["agent"]) for i, result in enumerate(results)]


def _rows(results: Sequence[Mapping[str, Any]], labels: Sequence[str] | None, open_loop: bool = False) -> list[tuple[str, dict[str, Any]]]:
    """(Method label, recomputed summary) of each results dict, in order: from its route
    records, or from its per-log records for open-loop results."""
    for index, result in enumerate(results):
        _check_results(result, f"results[{index}]")
    return [(label, summarize_open_loop(result["logs"]) if open_loop else summarize(result["routes"]))
            for label, result in zip(_row_names(results, labels), results)]


def _open_loop_table(rows: list[tuple[str, dict[str, Any]]], fmt: str) -> str:
    titles = [title for title, _, _, _ in OPEN_LOOP_COLUMNS]

    def cells(summary: Mapping[str, Any]) -> list[str]:
        return [f"{summary[key] * scale:.{decimals}f}" for _, key, scale, decimals in OPEN_LOOP_COLUMNS]

    if fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(["Method", "ADE_m", "FDE_m", "Collision_rate", "Expert_collision_rate", "Samples"])
        for label, summary in rows:
            writer.writerow([label, summary["ade_m"], summary["fde_m"], summary["collision_rate"], summary["expert_collision_rate"], summary["samples"]])
        return buffer.getvalue()
    if fmt == "markdown":
        lines = ["| Method | " + " | ".join(titles) + " |", "|:---|" + "---:|" * len(titles)]
        lines += ["| " + " | ".join([label.replace("|", "\\|"), *cells(summary)]) + " |" for label, summary in rows]
        return "\n".join(lines) + "\n"
    lines = ["% open loop: ADE and FDE in metres, Collision in percent of samples",
             "\\begin{tabular}{l" + "r" * len(titles) + "}", "\\hline", " & ".join(["Method", *map(latex_escape, titles)]) + " \\\\", "\\hline"]
    lines += [" & ".join([latex_escape(label), *cells(summary)]) + " \\\\" for label, summary in rows]
    lines += ["\\hline", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def _header() -> list[str]:
    return ["Method", *(title for title, _, _ in SCORE_COLUMNS), *(PER_KM_TITLES[key] for key in PER_KM_KEYS.values())]


def _formatted_cells(summary: Mapping[str, Any], plus_minus: str) -> list[str]:
    """The DS, RC, IS and per-km cells of one row, rounded for display."""
    cells = [
        f"{summary[f'{key}_mean']:.{decimals}f}{plus_minus}{summary[f'{key}_std']:.{decimals}f}" for _, key, decimals in SCORE_COLUMNS
    ]
    cells += [f"{summary['per_km'][key]:.{PER_KM_DECIMALS}f}" for key in PER_KM_KEYS.values()]
    return cells


def _markdown(rows: list[tuple[str, dict[str, Any]]]) -> str:
    header = _header()
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    for label, summary in rows:
        cells = [label.replace("|", "\\|"), *_formatted_cells(summary, " ± ")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _csv(rows: list[tuple[str, dict[str, Any]]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["Method"]
    for title, _, _ in SCORE_COLUMNS:
        header += [f"{title}_mean", f"{title}_std"]
    header += [PER_KM_TITLES[key] for key in PER_KM_KEYS.values()]
    writer.writerow(header)
    for label, summary in rows:
        row: list[Any] = [label]
        for _, key, _ in SCORE_COLUMNS:
            row += [summary[f"{key}_mean"], summary[f"{key}_std"]]
        row += [summary["per_km"][key] for key in PER_KM_KEYS.values()]
        writer.writerow(row)
    return buffer.getvalue()


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (``student_v2`` -> ``student\\_v2``)."""
    return "".join(_LATEX_SPECIAL.get(char, char) for char in text)


def _latex(rows: list[tuple[str, dict[str, Any]]]) -> str:
    header = _header()
    lines = [
        "% DS and RC in percent, IS in [0, 1] (mean $\\pm$ std over repetitions); infractions per km",
        "\\begin{tabular}{l" + "r" * (len(header) - 1) + "}",
        "\\hline",
        " & ".join(header) + " \\\\",
        "\\hline",
    ]
    for label, summary in rows:
        lines.append(" & ".join([latex_escape(label), *_formatted_cells(summary, " $\\pm$ ")]) + " \\\\")
    lines += ["\\hline", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def make_table(results: Sequence[Mapping[str, Any]], fmt: str = "markdown", labels: Sequence[str] | None = None) -> str:
    """A comparison table of evaluation results, one row per results dict, in order.

    Columns: Method, DS, RC, IS (``mean ± std`` over repetitions; DS and RC in
    percent with one decimal, IS with two) and infractions per km Ped, Veh, LC, Red,
    OR, Dev, TO, Blk (two decimals). The numbers come from ``summarize`` of each
    result's ``"routes"``; a ``"summary"`` in the dicts is not read.

    Open-loop results (``"mode": "open_loop"``) give the columns Method, ADE, FDE
    (metres, two decimals) and Collision (percent, two decimals), from
    ``summarize_open_loop`` of their ``"logs"``; CSV has ``ADE_m``, ``FDE_m``,
    ``Collision_rate`` and ``Expert_collision_rate`` (in [0, 1]) and ``Samples``.

    Args:
        results: results dicts, e.g. from ``load_results``.
        fmt: ``"markdown"``, ``"csv"`` (full-precision numbers, ``DS_mean``,
            ``DS_std``, ... columns) or ``"latex"``.
        labels: Method of each row; default each result's ``"agent"``.

    Returns:
        The table as text, ending with a newline.

    Raises:
        ValueError: for an unknown format, a label count that differs from the
        number of results, a malformed results dict, or closed-loop and open-loop
        results together.
    """
    _check_format(fmt)
    open_loop = [is_open_loop(result) for result in results]
    if any(open_loop):
        if not all(open_loop):
            raise ValueError("closed-loop and open-loop results make different tables: give them to separate `cat-gym table` calls")
        return _open_loop_table(_rows(results, labels, open_loop=True), fmt)
    rows = _rows(results, labels)
    if fmt == "markdown":
        return _markdown(rows)
    if fmt == "csv":
        return _csv(rows)
    return _latex(rows)


def paired_differences(baseline: Mapping[str, Any], other: Mapping[str, Any], key: str = "ds") -> dict[str, Any]:
    """Drive-by-drive differences ``other - baseline`` of a route score (DS by default).

    Drives are paired by ``(route, repetition)``: the same route with the same seeded
    traffic, so the spread of the routes' difficulty drops out (a method comparison on
    36 routes whose DS spread is +-30 points is read from these, not from the two
    means). Only the drives both results hold are paired.

    Returns:
        ``{"repetitions": {rep: stats}, "all": stats}`` where ``stats`` is ``{"mean",
        "se", "n"}``: the mean difference, its standard error (sample standard
        deviation over sqrt n; 0 for a single drive) and the number of drives.

    Raises:
        ValueError: for results of different suites, open-loop results, or no drive in
        common.
    """
    for result in (baseline, other):
        _check_results(result, "results")
        if is_open_loop(result):
            raise ValueError("paired differences are of closed-loop results (route score records)")
    if baseline["suite"] != other["suite"]:
        raise ValueError(f"cannot pair drives of suite {other['suite']!r} with drives of suite {baseline['suite']!r}")
    if key not in _ROUTE_NUMBER_KEYS:
        raise ValueError(f"unknown route score {key!r}; expected one of {_ROUTE_NUMBER_KEYS}")
    base = {(route["route"], int(route["repetition"])): float(route[key]) for route in baseline["routes"]}
    by_rep: dict[int, list[float]] = {}
    for route in other["routes"]:
        pair = (route["route"], int(route["repetition"]))
        if pair in base:
            by_rep.setdefault(pair[1], []).append(float(route[key]) - base[pair])
    if not by_rep:
        raise ValueError("the two results have no drive (route and repetition) in common")

    def stats(values: list[float]) -> dict[str, Any]:
        n = len(values)
        mean = sum(values) / n
        se = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1) / n) if n > 1 else 0.0
        return {"mean": mean, "se": se, "n": n}

    return {"repetitions": {rep: stats(by_rep[rep]) for rep in sorted(by_rep)}, "all": stats([v for rep in sorted(by_rep) for v in by_rep[rep]])}


def paired_table(results: Sequence[Mapping[str, Any]], fmt: str = "markdown", labels: Sequence[str] | None = None) -> str:
    """DS of each result after the first, drive by drive against the first: one row per
    result, columns per repetition and over all drives, ``mean ± standard error (n
    drives)`` of the differences (``paired_differences``). CSV has ``*_mean``, ``*_se``
    and ``*_n`` columns.

    Raises:
        ValueError: for fewer than two results, an unknown format, a label count that
        differs from the number of results, or results that cannot be paired.
    """
    _check_format(fmt)
    if len(results) < 2:
        raise ValueError("a paired table needs at least two results: the first is the baseline")
    names = _row_names(results, labels)
    diffs = [paired_differences(results[0], result) for result in results[1:]]
    reps = sorted({rep for diff in diffs for rep in diff["repetitions"]})
    columns = [*(f"rep {rep}" for rep in reps), "all"]

    def cells(diff: Mapping[str, Any], plus_minus: str) -> list[str]:
        out = []
        for stats in [diff["repetitions"].get(rep) for rep in reps] + [diff["all"]]:
            out.append("" if stats is None else f"{stats['mean']:+.1f}{plus_minus}{stats['se']:.1f} ({stats['n']})")
        return out

    if fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        header = ["Method", "Baseline"]
        for column in columns:
            name = column.replace(" ", "")
            header += [f"dDS_{name}_mean", f"dDS_{name}_se", f"dDS_{name}_n"]
        writer.writerow(header)
        for name, diff in zip(names[1:], diffs):
            row: list[Any] = [name, names[0]]
            for stats in [diff["repetitions"].get(rep) for rep in reps] + [diff["all"]]:
                row += ["", "", ""] if stats is None else [stats["mean"], stats["se"], stats["n"]]
            writer.writerow(row)
        return buffer.getvalue()
    if fmt == "markdown":
        lines = [f"DS against {names[0]}, drive by drive (mean ± standard error of the differences, drives paired):", "",
                 "| Method | " + " | ".join(columns) + " |", "|:---|" + "---:|" * len(columns)]
        lines += ["| " + " | ".join([name.replace("|", "\\|"), *cells(diff, " ± ")]) + " |" for name, diff in zip(names[1:], diffs)]
        return "\n".join(lines) + "\n"
    lines = [f"% DS against {latex_escape(names[0])}, drive by drive: mean $\\pm$ standard error of the differences (drives paired)",
             "\\begin{tabular}{l" + "r" * len(columns) + "}", "\\hline", " & ".join(["Method", *columns]) + " \\\\", "\\hline"]
    lines += [" & ".join([latex_escape(name), *cells(diff, " $\\pm$ ")]) + " \\\\" for name, diff in zip(names[1:], diffs)]
    lines += ["\\hline", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


REPEAT_GAP_S = 10.0
"""``collision_summary``: a vehicle collision this soon after the drive's previous one counts as a quick repeat."""


def collision_summary(result: Mapping[str, Any]) -> dict[str, Any]:
    """How an agent hits vehicles, from its route records: ``collisions`` (vehicle collisions over all drives),
    ``per_km``, ``same_actor`` (the share with a vehicle already hit on the same drive), ``quick_repeat`` (the share of
    those with an earlier one on the drive that came less than ``REPEAT_GAP_S`` after it) and ``median_gap_s`` (between
    consecutive vehicle collisions of a drive; None without two on any drive). Shares are None without collisions."""
    count = same = 0
    gaps: list[float] = []
    km = 0.0
    for route in result["routes"]:
        km += float(route.get("driven_m", 0.0)) / 1000.0
        seen: set[int] = set()
        last_t = None
        for infraction in route.get("infractions", []):
            if infraction["kind"] != "vehicle":
                continue
            count += 1
            actor = infraction.get("actor_id")
            same += actor in seen
            seen.add(actor)
            if last_t is not None:
                gaps.append(float(infraction["t"]) - last_t)
            last_t = float(infraction["t"])
    return {
        "collisions": count,
        "per_km": count / km if km > 0 else None,
        "same_actor": same / count if count else None,
        "quick_repeat": sum(gap < REPEAT_GAP_S for gap in gaps) / len(gaps) if gaps else None,
        "median_gap_s": float(statistics.median(gaps)) if gaps else None,
    }


def collision_table(results: Sequence[Mapping[str, Any]], fmt: str = "markdown", labels: Sequence[str] | None = None) -> str:
    """One row per result: its vehicle collisions (``collision_summary``): count, per km, the share with a car already
    hit on that drive, the share less than ``REPEAT_GAP_S`` after the drive's previous one, and the median gap.

    Raises:
        ValueError: for an unknown format or a label count that differs from the number of results.
    """
    _check_format(fmt)
    names = _row_names(results, labels)
    summaries = [collision_summary(result) for result in results]
    gap = f"{REPEAT_GAP_S:g}"
    if fmt == "csv":
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(["Method", "vehicle_collisions", "per_km", "same_vehicle_share", f"within_{gap}s_share", "median_gap_s"])
        for name, s in zip(names, summaries):
            writer.writerow([name, s["collisions"], *("" if s[k] is None else s[k] for k in ("per_km", "same_actor", "quick_repeat", "median_gap_s"))])
        return buffer.getvalue()

    def cells(s: Mapping[str, Any], percent: str) -> list[str]:
        def share(value):
            return "" if value is None else f"{100 * value:.0f}{percent}"

        return [str(s["collisions"]), "" if s["per_km"] is None else f"{s['per_km']:.2f}", share(s["same_actor"]), share(s["quick_repeat"]),
                "" if s["median_gap_s"] is None else f"{s['median_gap_s']:.1f}"]

    header = ["Method", "Vehicle collisions", "per km", "same vehicle again", f"< {gap} s after the last", "median gap (s)"]
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|:---|" + "---:|" * (len(header) - 1)]
        lines += ["| " + " | ".join([name.replace("|", "\\|"), *cells(s, " %")]) + " |" for name, s in zip(names, summaries)]
        return "\n".join(lines) + "\n"
    lines = ["% vehicle collisions over all drives; shares of them in percent, gaps between a drive's consecutive ones",
             "\\begin{tabular}{l" + "r" * (len(header) - 1) + "}", "\\hline", " & ".join(latex_escape(h).replace("<", "$<$") for h in header) + " \\\\", "\\hline"]
    lines += [" & ".join([latex_escape(name), *cells(s, "\\%")]) + " \\\\" for name, s in zip(names, summaries)]
    lines += ["\\hline", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def run_table(args: argparse.Namespace) -> int:
    """The ``cat-gym table`` command: read results files, print or write tables.

    Without ``--out`` the table is printed; with ``--out`` a single format goes to
    that file (or to ``table.<ext>`` inside it when it is a folder), and ``--format
    all`` writes ``table.md``, ``table.csv`` and ``table.tex`` into the folder.

    Raises:
        ValueError: for unreadable results, a label count that differs from the
        number of paths, ``--format all`` without ``--out``, or an ``--out`` that is a
        file where a folder is needed.
    """
    results = [load_results(path) for path in args.paths]
    formats = TABLE_FORMATS if args.format == "all" else (args.format,)
    if getattr(args, "paired", False) and getattr(args, "collisions", False):
        raise ValueError("--paired and --collisions are two different tables: give one")
    build = paired_table if getattr(args, "paired", False) else collision_table if getattr(args, "collisions", False) else make_table
    tables = {fmt: build(results, fmt, args.labels) for fmt in formats}
    if args.out is None:
        if len(formats) > 1:
            raise ValueError("--format all writes three files: give a folder with --out DIR")
        sys.stdout.write(tables[formats[0]])
        return 0
    out = Path(args.out)
    if len(formats) > 1 or out.is_dir() or args.out.endswith(("/", "\\")):
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is a file; --format {args.format} needs a folder")
        out.mkdir(parents=True, exist_ok=True)
        targets = {fmt: out / f"table{FILE_SUFFIX[fmt]}" for fmt in formats}
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        targets = {formats[0]: out}
    for fmt, target in targets.items():
        target.write_text(tables[fmt], encoding="utf-8")
        print(f"wrote {target}")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``table`` subcommand to ``subparsers`` (from ``add_subparsers``) and return its parser.

    The parser's default ``func`` is ``run_table``.
    """
    parser = subparsers.add_parser(
        "table",
        help="comparison tables (Markdown, CSV, LaTeX) from results files",
        description="One row per results file, in the layout of CaT's Table 1; summaries are recomputed from the route records.",
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help=f"a {RESULTS_FILE} or a folder holding one")
    parser.add_argument("--format", default="markdown", choices=(*TABLE_FORMATS, "all"), help="table format (default: markdown)")
    parser.add_argument("--labels", nargs="+", default=None, metavar="LABEL", help="Method of each row, one per PATH, given after the PATHs (default: the agent)")
    parser.add_argument(
        "--out",
        default=None,
        metavar="FILE_OR_DIR",
        help="write to this file, or into this folder as table.md/.csv/.tex (needed by --format all); default: print",
    )
    parser.add_argument(
        "--paired",
        action="store_true",
        help="instead: the DS of each PATH after the first against the first, drive by drive (same route and repetition), "
        "mean ± standard error of the differences per repetition and over all drives",
    )
    parser.add_argument(
        "--collisions",
        action="store_true",
        help=f"instead: how each PATH hits vehicles: collisions, per km, the share with a vehicle already hit on that drive, "
        f"the share less than {REPEAT_GAP_S:g} s after the drive's previous one, the median gap",
    )
    parser.set_defaults(func=run_table)
    return parser
