"""``cat-gym paper TABLE``: one command per comparison table of the CaT paper.

Each table is a list of rows (``TABLES``). A closed-loop row is its canonical result
``results/canonical/ROW_longest6.json`` (DESIGN section 11): when the file is there the
row is done and nothing runs again; when it is not, the row's steps run in order, each
skipped when its output exists and each resumable (the data collections of the
training set, the row's training, its ``cat-gym evaluate`` on longest6 with 3
repetitions, whose ``results.json`` becomes the canonical file). A row whose trainer is
not built yet waits and says for what. The open-loop table's rows are
``results/canonical/ROW_open_loop.json`` of ``cat-gym evaluate --open-loop`` on the
validation logs.

Then the table is written as Markdown, CSV and LaTeX: per row DS, RC and IS (mean ± std
over the repetitions), the paper's DS beside ours (REFERENCE.md; empty where it gives
none), and the DS difference to the table's first row drive by drive (the same route and
repetition: mean ± standard error), then the paper's ordering tested (``orderings``: each
pair of rows adjacent in the paper's DS, and whether ours keeps their order beyond two
standard errors of the paired difference), with the rows still missing listed below.
``--dry-run`` lists what would run and about how long it takes on 2 cores (an
evaluation's own ``elapsed_s`` where a run of the same agent exists, the estimates of
``MINUTES`` otherwise).
"""

from __future__ import annotations

import argparse
import csv
import html
import io
import json
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cat_gym.benchmark.table import latex_escape, load_results, paired_differences
from policies.teacher_agent import SHIPPED_TEACHERS

CANONICAL = Path("results/canonical")
RUNS = Path("runs/paper")
SUITE, REPETITIONS = "longest6", 3
TRAIN_ROUTES = "0:100,400:500,800:900,1200:1300,1600:1700,2000:2100,2400:2500,2800:2900"
VAL_ROUTES = "380:400,780:800,1180:1200,1580:1600,1980:2000,2380:2400,2780:2800,3180:3200"
DATA_STEPS = (("collect", ("collect", "--suite", "train", "--routes", TRAIN_ROUTES, "--out", "data/train"), "data/train", 800),
              ("collect", ("collect", "--suite", "train", "--routes", VAL_ROUTES, "--out", "data/val"), "data/val", 160))
"""(kind, cat-gym argv, output folder, scene logs it holds when done): the README's collections."""
OPEN_LOOP_STRIDE = 20
"""Table 2 measures every 20th usable tick of data/val (7,110 samples; the student takes about 2 minutes on 2 cores)."""
MINUTES = {"collect": 5.0, "train teacher": 60.0, "train rl": 370.0, "train student": 90.0, "train tcp": 60.0, "train bc": 60.0,
           "train lbc": 60.0, "evaluate": 25.0, "evaluate expert": 10.0, "evaluate open loop": 5.0}
"""Rough minutes per step on 2 cores where no measured run says better (README and bench figures:
the teacher's cpu schedule about an hour, the RL expert's 10M steps at about 450 steps/s)."""


@dataclass(frozen=True)
class Row:
    name: str
    """The row's canonical name: its file is ``results/canonical/NAME_longest6.json``."""
    label: str
    paper: float | None = None
    """The paper's DS for this row (REFERENCE.md; the four teachers' are CaT's Table 1 as the teacher issue quotes them),
    None where it gives none."""
    agent: str | None = None
    checkpoint: str | None = None
    """The checkpoint the evaluation drives (None: the agent's shipped one)."""
    train: tuple[str, ...] = ()
    """``cat-gym train`` arguments that make ``checkpoint`` (empty: nothing to train)."""
    waits: str | None = None
    """What the row waits for when it cannot run yet (a trainer not built)."""
    open_loop: bool = False
    agent_kwargs: dict = field(default_factory=dict)
    teacher: Row | None = None
    """A student row's teacher row when it is not the shipped teacher: its checkpoint is trained first."""

    @property
    def canonical(self) -> Path:
        return CANONICAL / f"{self.name}_{'open_loop' if self.open_loop else SUITE}.json"


def _teacher(channels: str, paper: float | None = None) -> Row:
    label = f"Teacher ({channels} BEV)"
    if channels == "full":  # the agent's default checkpoint, the shipped full teacher, is this row's
        return Row(f"teacher_{channels}", label, paper, "teacher")
    if channels in SHIPPED_TEACHERS:  # shipped (results/teacher_cpu_CHANNELS.md): evaluated, not trained again
        return Row(f"teacher_{channels}", label, paper, "teacher", f"policies/checkpoints/{SHIPPED_TEACHERS[channels].name}")
    train = ("teacher", "--data", "data/train", "--val-data", "data/val", "--preset", "cpu", "--bev-channels", channels,
             "--out", f"{RUNS}/teacher_{channels}")
    return Row(f"teacher_{channels}", label, paper, "teacher", f"{RUNS}/teacher_{channels}/best.pt", train)


def _student(name: str, label: str, paper: float | None, open_loop: bool = False) -> Row:
    """Row ``cat_NAME`` (or ``cat``): a student trained with ``--ablation NAME`` and driven as agent ``cat``; the rows without
    safety hints distil the ``history`` teacher (its shipped checkpoint, or trained first where it is not shipped)."""
    from cat_gym.training.student import ABLATIONS

    ablation = "cat" if name == "cat" else name.removeprefix("cat_")
    if ablation not in ABLATIONS:
        raise ValueError(f"row {name}: no student ablation {ablation!r}")
    train = ("student", "--data", "data/train", "--val-data", "data/val", "--preset", "cpu", "--ablation", ablation, "--out", f"{RUNS}/{name}")
    bev = ABLATIONS[ablation].get("teacher_bev")
    teacher = None if bev is None else _teacher(bev)
    if teacher is not None:
        train += ("--teacher", teacher.checkpoint)
    return Row(name, label, paper, "cat", f"{RUNS}/{name}/best.pt", train, open_loop=open_loop,
               teacher=teacher if teacher is not None and teacher.train else None)  # a teacher to train first


STUDENT_ROWS = {
    "cat_no_alignment_no_coaching_no_fd": ("CaT w/o alignment, coaching, FD", 39.48),
    "cat_no_alignment_no_coaching": ("CaT w/o alignment, coaching", 40.64),
    "cat_no_coaching_no_fd_no_sh": ("CaT w/o coaching, FD, safety hints", 44.10),
    "cat_no_coaching_no_sh": ("CaT w/o coaching, safety hints", 49.69),
    "cat_no_coaching": ("CaT w/o coaching", 55.55),
    "cat": ("CaT", 58.36),
}

TABLES: dict[str, list[Row]] = {
    "table1": [
        Row("expert", "Expert (privileged rules)", 72.0, "expert"),
        Row("rl_expert", "Roach-like RL expert", 60.1, "rl_expert", f"{RUNS}/rl_expert/best.zip",
            ("rl", "--out", f"{RUNS}/rl_expert", "--steps", "10000000")),
        _teacher("basic", 24.1), _teacher("history", 52.8), _teacher("forecast", 65.7), _teacher("full", 73.3),
        # the shipped TCP-like checkpoint is this row's (cat-gym train tcp --data data/train --val-data data/val --preset cpu;
        # results/tcp/README.md)
        Row("tcp", "TCP-like", None, "tcp", "policies/checkpoints/tcp_cpu.pt"),
        # the shipped behaviour-cloning checkpoint is this row's (results/bc/README.md)
        Row("bc", "Behaviour cloning", None, "bc", "policies/checkpoints/bc_cpu.pt"),
        # the shipped LBC-like checkpoint is this row's (results/lbc/README.md)
        Row("lbc", "LBC-like", None, "lbc", "policies/checkpoints/lbc_cpu.pt"),
        *[_student(name, label, paper) for name, (label, paper) in STUDENT_ROWS.items()],
        # the shipped CaT student after two DAgger rounds (results/student/README.md): more training and on-policy data than
        # the other rows, so a row of its own beside them, not in their place
        Row("cat_dagger", "CaT + two DAgger rounds", None, "cat", "policies/checkpoints/cat_cpu_dagger.pt"),
    ],
    "table2": [
        Row("teacher_full", "Teacher (full BEV)", None, "teacher", open_loop=True),
        _student("cat", "CaT", None, open_loop=True),
        _student("cat_no_fd", "CaT w/o feature distillation", None, open_loop=True),
    ],
    "table3": [_student(n, label, paper) for n, label, paper in (
        ("cat_no_coaching_no_fd_no_sh", "no FD", 44.10), ("cat_fd_one_layer", "one layer", 45.23), ("cat_fd_l2", "three layers, L2", 49.31),
        ("cat_fd_l2_cd", "three layers, L2 + CD", 51.95), ("cat_no_coaching", "full FD", 55.55))],
    "table5": [_student(n, label, paper) for n, label, paper in (
        ("cat_no_coaching", "lambda_0 = 0 (no coaching)", 55.55), ("cat", "lambda_0 = 0.5 (CaT)", 58.36),
        ("cat_lambda08", "lambda_0 = 0.8", 51.76), ("cat_periodic", "periodic coaching", None),
        ("cat_hard_mining", "hard-example mining", 44.92))],
    "table6": [_student(n, label, paper) for n, label, paper in (
        ("cat_no_aux", "neither auxiliary loss", 48.07), ("cat_cmd_only", "command loss only", 50.70),
        ("cat_seg_only", "segmentation loss only", 53.23), ("cat_no_coaching", "both", 55.55))],
}
"""The rows of each table. Paper figures: REFERENCE.md ("CaT training": the ablation rows) and
the expert's and Roach's DS quoted in the RL-expert issue (72.0, 60.1); None where neither gives one."""


@dataclass
class Step:
    kind: str
    argv: tuple[str, ...]
    done: Callable[[], bool]
    minutes: float
    after: Callable[[], None] | None = None
    """Run once the step's command has finished (the evaluation's copy into the canonical folder)."""

    @property
    def command(self) -> str:
        import shlex

        return "cat-gym " + " ".join(shlex.quote(a) for a in self.argv)


def _logs(folder: str) -> int:
    return len(list(Path(folder).glob("*.h5"))) if Path(folder).is_dir() else 0


CAMERA_AGENTS = ("cat", "tcp", "bc", "lbc")
"""Agents that drive from the cameras: each tick renders them and runs a camera model, several times the BEV agents' cost."""


def _measured_minutes(agent: str) -> float | None:
    """Minutes of an existing longest6 evaluation of ``agent`` (its ``elapsed_s``), or, for a camera agent without one,
    of another camera agent's; None when there is none."""
    measured: dict[str, float] = {}
    for path in sorted(CANONICAL.glob(f"*_{SUITE}.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if data.get("repetitions") == REPETITIONS and data.get("elapsed_s"):
            measured.setdefault(data.get("agent"), float(data["elapsed_s"]) / 60.0)
    if agent in measured:
        return measured[agent]
    cameras = [measured[name] for name in CAMERA_AGENTS if name in measured]
    return max(cameras) if agent in CAMERA_AGENTS and cameras else None


def row_steps(row: Row) -> list[Step]:
    """What is left to make ``row``'s canonical file (empty when it is there or the row waits)."""
    if row.canonical.is_file() or row.waits:
        return []
    steps: list[Step] = []
    if row.train and not Path(row.checkpoint).is_file():
        if "--data" in row.train:
            for kind, argv, folder, count in DATA_STEPS:
                steps.append(Step(kind, argv, lambda f=folder, c=count: _logs(f) >= c, MINUTES[kind]))
        if row.teacher is not None:
            teacher = row.teacher
            steps.append(Step("train teacher", ("train", *teacher.train), lambda: Path(teacher.checkpoint).is_file(), MINUTES["train teacher"]))
        steps.append(Step(f"train {row.train[0]}", ("train", *row.train), lambda: Path(row.checkpoint).is_file(), MINUTES[f"train {row.train[0]}"]))
    out = RUNS / row.canonical.stem
    argv = ["evaluate", "--agent", row.agent]
    if row.open_loop:
        argv += ["--open-loop", "--data", "data/val", "--stride", str(OPEN_LOOP_STRIDE), "--out", str(out)]
        if not any(s.kind == "collect" for s in steps):
            steps += [Step(kind, a, lambda f=folder, c=count: _logs(f) >= c, MINUTES[kind]) for kind, a, folder, count in DATA_STEPS[1:]]
        minutes = MINUTES["evaluate open loop"]
    else:
        argv += ["--suite", SUITE, "--repetitions", str(REPETITIONS), "--seed", "0", "--out", str(out)]
        minutes = _measured_minutes(row.agent) or MINUTES["evaluate expert" if row.agent == "expert" else "evaluate"]
    if row.checkpoint:
        argv += ["--checkpoint", row.checkpoint]
    if row.agent_kwargs:
        argv += ["--agent-kwargs", json.dumps(row.agent_kwargs)]

    def promote() -> None:
        CANONICAL.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "results.json", row.canonical)

    steps.append(Step("evaluate", tuple(argv), row.canonical.is_file, minutes, promote))
    return steps


def plan(table: str) -> tuple[list[tuple[Row, list[Step]]], list[Row]]:
    """(rows with their steps left, rows that wait) of ``table``; a step shared by rows (a
    collection) is listed once."""
    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    seen: set[tuple[str, ...]] = set()
    todo, waiting = [], []
    for row in TABLES[table]:
        if row.waits and not row.canonical.is_file():
            waiting.append(row)
            continue
        steps = []
        for step in row_steps(row):
            if step.argv not in seen and not step.done():
                seen.add(step.argv)
                steps.append(step)
        todo.append((row, steps))
    return todo, waiting


def _fmt(mean: float, std: float, decimals: int) -> tuple[str, str]:
    return f"{mean:.{decimals}f}", f"{std:.{decimals}f}"


def table_rows(table: str) -> list[dict[str, Any]]:
    """One dict per row whose canonical file exists: label, paper DS, our summary, paired DS difference
    to the first such row."""
    rows, first = [], None
    for row in TABLES[table]:
        if not row.canonical.is_file():
            continue
        data = load_results(row.canonical)
        entry: dict[str, Any] = {"row": row.name, "label": row.label, "paper_ds": row.paper, "open_loop": row.open_loop}
        if row.open_loop:
            entry["summary"] = data["summary"]
        else:
            entry["summary"] = data["summary"]
            if first is None:
                first = data
            elif first is not data:
                try:
                    entry["paired"] = paired_differences(first, data)["all"]
                except ValueError:
                    entry["paired"] = None
        rows.append(entry)
    return rows


def orderings(table: str) -> list[dict[str, Any]]:
    """The paper's ordering of a closed-loop table, tested: the rows that have both a paper DS and a canonical file,
    sorted by the paper's DS, and for each adjacent pair (``higher``, ``lower`` in the paper) our DS difference
    ``higher - lower`` (``ours``), the drive-by-drive difference where they share drives (``paired``: mean, se, n) and
    ``verdict``: ``holds`` or ``reversed`` where the paired mean lies more than two standard errors from 0 (the
    means' difference where they share no drives), else ``within noise``."""
    if TABLES[table][0].open_loop:
        return []
    rows = []
    for row in TABLES[table]:
        if row.paper is not None and row.canonical.is_file():
            rows.append((row, load_results(row.canonical)))
    rows.sort(key=lambda item: -item[0].paper)
    out = []
    for (high, high_data), (low, low_data) in zip(rows, rows[1:]):
        ours = high_data["summary"]["ds_mean"] - low_data["summary"]["ds_mean"]
        try:
            paired = paired_differences(low_data, high_data)["all"]
        except ValueError:
            paired = None
        if paired is not None and paired["n"] > 1:
            verdict = "within noise" if abs(paired["mean"]) <= 2.0 * paired["se"] else ("holds" if paired["mean"] > 0 else "reversed")
        else:
            verdict = "holds" if ours > 0 else "reversed"
        out.append({"higher": high.label, "lower": low.label, "paper": high.paper - low.paper, "ours": ours, "paired": paired,
                    "verdict": verdict})
    return out


def ordering_lines(table: str) -> list[str]:
    """``orderings(table)`` as sentences."""
    lines = []
    for o in orderings(table):
        p = o["paired"]
        measured = f"{o['ours']:+.1f}" + (f" (paired {p['mean']:+.1f} ± {p['se']:.1f}, {p['n']} drives)" if p else "")
        lines.append(f"{o['higher']} > {o['lower']} (paper {o['paper']:+.2f}): {o['verdict']}, ours {measured}")
    return lines


def render(table: str, fmt: str) -> str:
    """The table in ``markdown``, ``csv``, ``latex`` or ``html`` (the results page's), the rows
    still missing listed after it (all but CSV)."""
    rows = table_rows(table)
    open_loop = TABLES[table][0].open_loop
    if open_loop:
        header = ["Method", "ADE (m)", "FDE (m)", "Collision (%)"]
        keys = (("ade_m", 2), ("fde_m", 2), ("collision_rate", 2))
    else:
        header = ["Method", "DS", "RC", "IS", "Paper DS", "DS vs first row (paired)"]
    body = []
    for r in rows:
        s = r["summary"]
        if open_loop:
            body.append([r["label"]] + [f"{100 * s[k] if k == 'collision_rate' else s[k]:.{d}f}" for k, d in keys])
            continue
        cells = [r["label"]]
        for key, decimals in (("ds", 1), ("rc", 1), ("is", 2)):
            mean, std = _fmt(s[f"{key}_mean"], s[f"{key}_std"], decimals)
            cells.append((mean, std))
        cells.append("" if r["paper_ds"] is None else f"{r['paper_ds']:.2f}")
        p = r.get("paired")
        cells.append("" if not p else (f"{p['mean']:+.1f}", f"{p['se']:.1f}"))
        body.append(cells)
    missing = [row for row in TABLES[table] if not row.canonical.is_file()]
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf)
        if open_loop:
            writer.writerow(["method"] + [k for k, _ in keys])
            for r in rows:
                writer.writerow([r["label"]] + [r["summary"][k] for k, _ in keys])
        else:
            writer.writerow(["method", "ds_mean", "ds_std", "rc_mean", "rc_std", "is_mean", "is_std", "paper_ds", "paired_ds_mean", "paired_ds_se"])
            for r in rows:
                s, p = r["summary"], r.get("paired") or {}
                writer.writerow([r["label"], s["ds_mean"], s["ds_std"], s["rc_mean"], s["rc_std"], s["is_mean"], s["is_std"],
                                 "" if r["paper_ds"] is None else r["paper_ds"], p.get("mean", ""), p.get("se", "")])
        return buf.getvalue()
    pm = r" $\pm$ " if fmt == "latex" else " ± "

    def cell(c) -> str:
        text = f"{c[0]}{pm}{c[1]}" if isinstance(c, tuple) else c
        if fmt == "html":
            return html.escape(text)
        return latex_escape(text) if fmt == "latex" and not isinstance(c, tuple) else text

    waits = [f"{row.label}: {row.waits or 'not evaluated yet (cat-gym paper ' + table + ' runs it)'}" for row in missing]
    ordered = ordering_lines(table)
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|:---|" + "---:|" * (len(header) - 1)]
        lines += ["| " + " | ".join(cell(c) for c in cells) + " |" for cells in body]
        if ordered:
            lines += ["", "The paper's ordering (adjacent rows by its DS):", ""] + [f"- {line}" for line in ordered]
        if waits:
            lines += ["", "Missing rows: " + "; ".join(waits) + "."]
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        lines = [r"\begin{tabular}{l" + "r" * (len(header) - 1) + "}", r"\hline", " & ".join(latex_escape(h) for h in header) + r" \\", r"\hline"]
        lines += [" & ".join(cell(c) for c in cells) + r" \\" for cells in body]
        lines += [r"\hline", r"\end{tabular}"]
        if waits:
            lines.append("% missing rows: " + "; ".join(waits))
        return "\n".join(lines) + "\n"
    if fmt == "html":
        lines = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"]
        lines += ["<tr>" + "".join(f"<td>{cell(c)}</td>" for c in cells) + "</tr>" for cells in body]
        lines.append("</table>")
        if ordered:
            lines.append("<p>The paper's ordering (adjacent rows by its DS):</p><ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in ordered)
                         + "</ul>")
        if waits:
            lines.append("<p class='missing'>" + html.escape("Missing rows: " + "; ".join(waits) + ".") + "</p>")
        return "\n".join(lines) + "\n"
    raise ValueError(f"unknown format {fmt!r}; expected markdown, csv, latex or html")


def run_paper(args: argparse.Namespace) -> int:
    """The ``cat-gym paper`` command."""
    todo, waiting = plan(args.table)
    steps = [(row, step) for row, row_steps_ in todo for step in row_steps_]
    if args.dry_run:
        total = sum(step.minutes for _, step in steps)
        print(f"cat-gym paper {args.table}: {len(TABLES[args.table])} rows, {sum(1 for _, s in todo if not s)} done, "
              f"{len({r.name for r, _ in steps})} to run ({len(steps)} steps, about {total / 60:.1f} h on 2 cores), {len(waiting)} waiting")
        for row, step in steps:
            print(f"  {row.name:<40} {step.minutes:6.0f} min  {step.command}")
        for row in waiting:
            print(f"  {row.name:<40}      -  {row.waits}")
        return 0
    from cat_gym.cli import main as cli_main

    for row, step in steps:
        if step.done():
            continue
        print(f"cat-gym paper {args.table}: {row.name}: {step.command}", flush=True)
        code = cli_main(list(step.argv))
        if code:
            raise RuntimeError(f"{step.command} exited with {code}: fix it and run cat-gym paper {args.table} again (finished steps are kept)")
        if step.after is not None:
            step.after()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for fmt, suffix in (("markdown", ".md"), ("csv", ".csv"), ("latex", ".tex")):
        (out / f"{args.table}{suffix}").write_text(render(args.table, fmt), encoding="utf-8")
    sys.stdout.write(render(args.table, "markdown"))
    print(f"wrote {out}/{args.table}.md, .csv, .tex")
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("paper", help="a table of the CaT paper: run what is missing, then write it (Markdown, CSV, LaTeX)",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("table", choices=tuple(TABLES), help="table1 (main), table2 (open loop), table3 (FD layers), table5 (coaching), "
                        "table6 (auxiliary tasks)")
    parser.add_argument("--dry-run", action="store_true", help="list what would run and about how long it takes, run nothing")
    parser.add_argument("--out", default="results/paper", help="folder of TABLE.md, TABLE.csv, TABLE.tex")
    parser.set_defaults(func=run_paper)
    return parser
