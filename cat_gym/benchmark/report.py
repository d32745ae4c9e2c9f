"""``cat-gym report --out site/``: one static HTML page of the results, opened from disk.

The page holds every table of ``cat-gym paper`` (the rows with canonical results; the
missing ones listed), figures made here with matplotlib (the BEV's 21 channels as panels,
the paper's Fig. 3; the first distilled feature map of the teacher and the students, Fig. 4; DS per canonical longest6 row with its spread over the repetitions;
the RL expert's learning curve and the one trainer's curves where runs have them), videos (each agent of
``FILMED_AGENTS`` on one ``quick`` route, filmed here, and the demo's where it has been
run) and the command behind each figure and table. Everything the page shows lies beside ``index.html``; nothing is
fetched from elsewhere.
"""

from __future__ import annotations

import html
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cat_gym.benchmark import paper
from cat_gym.files import PROJECT_ROOT, shown_path

FIGURES = "figures"
RL_CURVE = PROJECT_ROOT / "results" / "rl_expert" / "curve.json"
"""The shipped RL expert's learning curve, with its choice on ``town0205`` (``results/rl_expert/README.md``)."""


@dataclass
class ReportConfig:
    out: str = "site"
    video: bool = True
    """Film each agent of ``FILMED_AGENTS`` that has a checkpoint on one ``quick`` route (about 20 s each)."""
    rl_run: str = "runs/rl_expert"
    """A ``cat-gym train rl`` run whose ``curve.json`` is plotted; without one, the shipped expert's
    curve (``RL_CURVE``) is."""
    train_runs: str = "runs/teacher_full,runs/teacher_dagger1"
    """Runs of the one trainer (comma separated) whose ``history.json`` is plotted (absent ones skipped)."""


def _savefig(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure_bev_channels(path: Path, route: int = 1) -> str:
    """The 21 BEV channels of ``CatUrban-Teacher-v0`` 8 s into ``quick`` route ``route``, driven by the
    expert, beside their colour picture. Returns the figure's caption."""
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cat_gym.benchmark.suites import get_suite
    from cat_gym.sensors.bev_layout import BEV_CHANNEL_NAMES
    from cat_gym.sensors.colorize import colorize_bev
    from policies.agents import load_agent

    spec = get_suite("quick")[route]
    env = gym.make("CatUrban-Teacher-v0", traffic="dense")
    agent = load_agent("expert")
    obs, _ = env.reset(seed=0, options={"route": spec.build_route()})
    agent.reset(env)
    for _ in range(80):
        obs, *_ = env.step(agent.act(env, obs))
    env.close()
    bev = obs["bev"]
    fig, axes = plt.subplots(4, 6, figsize=(12, 8.4))
    for k, ax in enumerate(axes.flat):
        ax.set_axis_off()
        if k < len(BEV_CHANNEL_NAMES):
            ax.imshow(bev[k], cmap="gray", vmin=0, vmax=255)
            ax.set_title(BEV_CHANNEL_NAMES[k], fontsize=8)
        elif k == len(BEV_CHANNEL_NAMES):
            ax.imshow(colorize_bev(bev))
            ax.set_title("colour (render)", fontsize=8)
    fig.tight_layout()
    _savefig(fig, path)
    return f"The 21 BEV channels of CatUrban-Teacher-v0 (192 px, 5 px/m), 8 s into {spec.name} in dense traffic, the expert driving."


def figure_ds_bars(path: Path) -> str | None:
    """DS (mean and std over the repetitions) of every canonical longest6 row, as bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cat_gym.benchmark.table import load_results

    rows = []
    for file in sorted(paper.CANONICAL.glob(f"*_{paper.SUITE}.json")):
        s = load_results(file)["summary"]
        rows.append((file.stem.removesuffix(f"_{paper.SUITE}"), s["ds_mean"], s["ds_std"]))
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(rows)), 3.6))
    ax.bar(range(len(rows)), [r[1] for r in rows], yerr=[r[2] for r in rows], capsize=4, color="#4c72b0")
    ax.set_xticks(range(len(rows)), [r[0] for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel(f"DS on {paper.SUITE}")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    _savefig(fig, path)
    return f"DS of each canonical {paper.SUITE} row (results/canonical/): mean and std over the repetitions."


FEATURE_ROWS = {"CaT": "cat", "output-distilled (no FD)": "cat_no_fd", "no alignment": "cat_no_alignment_no_coaching"}
"""The students of the feature-map figure (the paper's Fig. 4): label -> ``cat-gym paper`` row, whose run's ``best.pt``
is drawn where it exists (CaT: else the shipped ``cat_cpu.pt``)."""


def feature_checkpoints() -> dict[str, Path]:
    """The checkpoints of ``FEATURE_ROWS`` that exist, by label."""
    from policies.student.agent import SHIPPED_CHECKPOINT

    found = {}
    for label, row in FEATURE_ROWS.items():
        path = paper.RUNS / row / "best.pt"
        if not path.is_file() and row == "cat":
            path = SHIPPED_CHECKPOINT
        if path.is_file():
            found[label] = path
    return found


def figure_feature_maps(path: Path, students: dict[str, Path], route: int = 1) -> str | None:
    """The first distilled BEV feature map (level 1) of the shipped teacher beside the same map of each student in
    ``students`` (label -> checkpoint), on one observation 8 s into ``quick`` route ``route`` with the expert driving:
    each map's mean absolute activation over its channels, scaled to its own maximum (the paper's Fig. 4).
    None when no student is given."""
    if not students:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from cat_gym.benchmark.suites import get_suite
    from cat_gym.envs.student import CatUrbanBothEnv
    from cat_gym.sensors.colorize import colorize_bev
    from policies.agents import load_agent
    from policies.student.agent import load_student
    from policies.teacher_agent import SHIPPED_CHECKPOINT, load_teacher

    teacher, _ = load_teacher(SHIPPED_CHECKPOINT)
    models = {label: load_student(ckpt)[0] for label, ckpt in students.items()}
    settings = [m.cfg.env_settings() for m in models.values()]
    if any(s != settings[0] for s in settings):
        raise ValueError(f"the students read different cameras {settings}: draw them in separate figures")
    spec = get_suite("quick")[route]
    env = CatUrbanBothEnv(traffic="dense", **settings[0], **teacher.cfg.env_settings())
    agent = load_agent("expert")
    obs, _ = env.reset(seed=0, options={"route": spec.build_route()})
    agent.reset(env)
    for _ in range(80):
        obs, *_ = env.step(agent.act(env, obs))
    env.close()
    batch = {k: torch.as_tensor(obs[k]).unsqueeze(0) for k in ("bev", "rgb_left", "rgb_front", "rgb_right", "goal", "speed")}
    maps = {}
    with torch.no_grad():
        maps["teacher (BEV)"] = teacher(batch["bev"], batch["speed"], batch["goal"])["features"][0][0]
        for label, model in models.items():
            maps[label] = model(batch["rgb_left"], batch["rgb_front"], batch["rgb_right"], batch["speed"], batch["goal"])["features"][0][0]
    panels = 2 + len(maps)
    fig, axes = plt.subplots(1, panels, figsize=(2.6 * panels, 3.2))
    axes[0].imshow(obs["rgb_front"].transpose(1, 2, 0))
    axes[0].set_title("front camera", fontsize=8)
    axes[1].imshow(colorize_bev(obs["bev"]))
    axes[1].set_title("teacher's BEV", fontsize=8)
    for ax, (label, fmap) in zip(axes[2:], maps.items()):
        energy = fmap.abs().mean(0)
        ax.imshow((energy / energy.max().clamp_min(1e-12)).numpy(), cmap="magma", vmin=0, vmax=1)
        ax.set_title(f"{label}\n{tuple(fmap.shape)}", fontsize=8)
    for ax in axes:
        ax.set_axis_off()
    fig.tight_layout()
    _savefig(fig, path)
    return ("The first distilled BEV feature map (mean |activation| over channels) of the shipped teacher and of "
            + ", ".join(f"{label} ({shown_path(ckpt, outside='name')})" for label, ckpt in students.items()) + f", 8 s into {spec.name} (the paper's Fig. 4).")


FILMED_AGENTS = ("expert", "teacher", "rl_expert", "cat", "tcp", "bc", "lbc")
"""Agents the page films on one route, each with its shipped checkpoint (skipped when it has none); a camera agent's
film has its cameras above the colour BEV."""
FILM_ROUTE, FILM_TICKS = 1, 600


def film_agent(name: str, path: Path, route: int = FILM_ROUTE, ticks: int = FILM_TICKS) -> str | None:
    """An mp4 of agent ``name`` driving ``quick`` route ``route`` for at most ``ticks`` ticks (the
    colour BEV of its env's ``render``); its caption, or None when the agent cannot be loaded
    (a learned agent without its checkpoint)."""
    import importlib

    from cat_gym.benchmark.evaluate import ENV_CLASSES
    from cat_gym.benchmark.suites import get_suite
    from cat_gym.video import VideoWriter
    from policies.agents import load_agent

    try:
        agent = load_agent(name)
    except FileNotFoundError:
        return None
    spec = get_suite("quick")[route]
    module, cls = ENV_CLASSES[agent.observation].split(":")
    env = getattr(importlib.import_module(module), cls)(render_mode="rgb_array", traffic=spec.traffic,
                                                        **dict(getattr(agent, "env_settings", {}) or {}))
    obs, _ = env.reset(seed=0, options={"route": spec.build_route(), "weather": spec.weather, "scenarios": spec.scenarios})
    agent.reset(env)
    video = VideoWriter(path, fps=env.metadata["render_fps"], scale=2)
    info: dict = {}
    for _ in range(ticks):
        video.write(env.render())
        obs, _, terminated, truncated, info = env.step(agent.act(env, obs))
        if terminated or truncated:
            break
    video.close()
    env.close()
    return (f"{name} on {spec.name}, at most {ticks // 10} s (seed 0): route completion {info.get('route_completion', 0.0):.0f} %, "
            f"{len(info.get('infractions', []))} infraction(s).")


def figure_training_curves(path: Path, runs: dict[str, Path]) -> str | None:
    """Training and validation loss and validation ADE per epoch of the one trainer's runs
    (``history.json`` of each run folder in ``runs``: label -> folder; absent ones skipped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    histories = {label: json.loads((folder / "history.json").read_text()) for label, folder in runs.items()
                 if (folder / "history.json").is_file()}
    histories = {label: h for label, h in histories.items() if h}
    if not histories:
        return None
    fig, (loss, ade) = plt.subplots(1, 2, figsize=(9, 3.4))
    for label, history in histories.items():
        epochs = [e["epoch"] for e in history]
        line, = loss.plot(epochs, [e["train_total"] for e in history], "o-", label=f"{label} train")
        loss.plot(epochs, [e["val_loss_total"] for e in history], "s--", color=line.get_color(), label=f"{label} val")
        ade.plot(epochs, [e["val_ade_m"] for e in history], "o-", color=line.get_color(), label=label)
    loss.set_xlabel("epoch"), loss.set_ylabel("loss"), loss.legend(fontsize=7), loss.grid(alpha=0.3)
    ade.set_xlabel("epoch"), ade.set_ylabel("validation ADE (m)"), ade.legend(fontsize=7), ade.grid(alpha=0.3)
    fig.tight_layout()
    _savefig(fig, path)
    return "Training curves of " + ", ".join(f"{label} ({runs[label]})" for label in histories) + ": loss per epoch and validation ADE."


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>cat-gym results</title>
<style>
body {{ font-family: sans-serif; max-width: 1100px; margin: 2em auto; line-height: 1.4; }}
table {{ border-collapse: collapse; margin: 1em 0; }} th, td {{ border: 1px solid #bbb; padding: 3px 8px; text-align: right; }}
th:first-child, td:first-child {{ text-align: left; }} code {{ background: #f3f3f3; padding: 1px 4px; }}
img, video {{ max-width: 100%; }} .missing {{ color: #666; font-size: 90%; }}
</style></head>
<body>
<h1>cat-gym results</h1>
<p>Every table row is a canonical result (<code>results/canonical/</code>, each with its command and provenance);
every figure was drawn by <code>{command}</code>.</p>
{sections}
<script>
window.addEventListener("load", function () {{
  var images = Array.prototype.slice.call(document.images);
  document.body.setAttribute("data-images", images.length);
  document.body.setAttribute("data-images-loaded", images.every(function (i) {{ return i.complete && i.naturalWidth > 0; }}));
}});
</script>
</body></html>
"""


def figure_rl_curve(path: Path, run: Path) -> str | None:
    """The RL expert's learning curve from ``run/curve.json`` (a ``cat-gym train rl`` run), or from
    ``RL_CURVE`` when the run has none (a fresh clone); returns the caption, or None without either."""
    curve_path = run / "curve.json"
    if not curve_path.is_file():
        curve_path = RL_CURVE
    if not curve_path.is_file():
        return None
    from baselines.rl_expert.train import plot_curve

    curve = json.loads(curve_path.read_text())
    plot_curve(curve["curve"], path, curve.get("town0205"))
    commands = "; ".join(curve["commands"]) if "commands" in curve else curve["command"]
    return f"The RL expert's validation DS, RC and IS against environment steps ({commands}; {shown_path(curve_path)})."


def build_report(cfg: ReportConfig, progress: bool = True) -> Path:
    """Write ``cfg.out/index.html`` and its figures and videos; returns the page's path."""
    out = Path(cfg.out)
    figures = out / FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    sections: list[str] = []
    command = "cat-gym report --out " + cfg.out + ("" if cfg.video else " --no-video")
    for table in paper.TABLES:
        sections.append(f"<h2 id='{table}'>{table}</h2>\n<p><code>cat-gym paper {table}</code></p>\n{paper.render(table, 'html')}")
    captions: list[tuple[str, str]] = []
    captions.append((f"{FIGURES}/bev_channels.png", figure_bev_channels(figures / "bev_channels.png")))
    bars = figure_ds_bars(figures / "ds_bars.png")
    if bars:
        captions.append((f"{FIGURES}/ds_bars.png", bars))
    rl_curve = figure_rl_curve(figures / "rl_expert_curve.png", Path(cfg.rl_run))
    if rl_curve:
        captions.append((f"{FIGURES}/rl_expert_curve.png", rl_curve))
    runs = {Path(r).name: Path(r) for r in cfg.train_runs.split(",") if r.strip()}
    curves = figure_training_curves(figures / "training_curves.png", runs)
    if curves:
        captions.append((f"{FIGURES}/training_curves.png", curves))
    features = figure_feature_maps(figures / "feature_maps.png", feature_checkpoints())
    if features:
        captions.append((f"{FIGURES}/feature_maps.png", features))
    sections.append("<h2>Figures</h2>\n" + "\n".join(
        f"<figure><img src='{html.escape(src)}' alt='{html.escape(text)}'><figcaption>{html.escape(text)}</figcaption></figure>"
        for src, text in captions))
    videos: list[tuple[str, str]] = []
    if cfg.video:
        for name in FILMED_AGENTS:
            caption = film_agent(name, figures / f"{name}_quick{FILM_ROUTE}.mp4")
            if caption:
                videos.append((f"{FIGURES}/{name}_quick{FILM_ROUTE}.mp4", caption))
    demo = Path("runs/demo/demo.mp4")
    if demo.is_file():
        shutil.copyfile(demo, figures / "demo.mp4")
        videos.append((f"{FIGURES}/demo.mp4", "cat-gym demo: the expert on the quick suite (three cameras above the colour BEV)."))
    if videos:
        sections.append("<h2>Videos</h2>\n" + "\n".join(
            f"<figure><video controls src='{html.escape(src)}'></video><figcaption>{html.escape(text)} "
            f"<a href='{html.escape(src)}'>{html.escape(src)}</a></figcaption></figure>" for src, text in videos))
    commands: list[Any] = sorted({json.loads(f.read_text()).get("command", "") for f in paper.CANONICAL.glob("*.json")} - {""})
    sections.append("<h2>Commands of the canonical results</h2>\n<ul>" + "".join(f"<li><code>{html.escape(c)}</code></li>" for c in commands)
                    + "</ul>")
    page = out / "index.html"
    page.write_text(PAGE.format(command=html.escape(command), sections="\n".join(sections)), encoding="utf-8")
    if progress:
        print(f"wrote {page} ({len(captions)} figures, {len(videos)} videos, {len(paper.TABLES)} tables)")
    return page


def add_parser(subparsers: Any):
    parser = subparsers.add_parser("report", help="one static HTML page of the tables, figures and videos (opens from disk)")
    parser.add_argument("--out", default="site", help="folder of index.html and its figures")
    parser.add_argument("--no-video", dest="video", action="store_false", help="do not film the agents for the page")
    parser.add_argument("--rl-run", default="runs/rl_expert", help="a cat-gym train rl run whose learning curve is drawn")
    parser.add_argument("--train-runs", default=ReportConfig.train_runs, help="runs of cat-gym train (comma separated) whose curves are drawn")
    parser.set_defaults(func=run_report)
    return parser


def run_report(args) -> int:
    build_report(ReportConfig(out=args.out, video=args.video, rl_run=args.rl_run, train_runs=args.train_runs))
    return 0
