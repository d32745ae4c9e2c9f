"""``cat-gym demo``: the main job on embedded defaults.

At this stage:

1. the privileged expert and, for contrast, the naive constant-speed route
   follower are evaluated on the ``quick`` suite (``cat-gym evaluate``, resumable,
   in parallel workers); their rows of CaT's Table 1 are printed and written as
   Markdown;
2. the expert drives one route of ``CatUrban-Student-v0`` (three cameras) and a
   video shows the cameras above the colour BEV.

Later issues add data collection, training and the learned agents.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
from tqdm import tqdm

import cat_gym  # noqa: F401  (registers the environments)
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.benchmark.suites import get_suite
from cat_gym.benchmark.table import make_table
from cat_gym.video import VideoWriter
from policies.agents import load_agent


@dataclass
class DemoConfig:
    out: str = "runs/demo"
    """Folder for the evaluations, the table, the video and the score record."""
    suite: str = "quick"
    video_route: int = 2
    """Position in the suite of the route filmed."""
    workers: int = 2
    seed: int = 0
    max_steps: int = 1500
    """At most this many ticks (150 s) of the filmed drive."""
    preset: str = "paper"
    """Camera size of the filmed drive (``paper``: 3 x 480x270; ``cpu``: 3 x 160x90)."""


def run_demo(cfg: DemoConfig) -> dict:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    results = []
    for agent in ("expert", "route_follower"):
        print(f"demo: {agent} on the {cfg.suite} suite")
        results.append(evaluate(EvalConfig(agent=agent, suite=cfg.suite, out=str(out / f"evaluate_{agent}"), workers=cfg.workers, seed=cfg.seed)))
    table = make_table(results, "markdown")
    (out / "table.md").write_text(table + "\n")
    print(table)
    record = film(cfg, out)
    print(f"demo done in {time.perf_counter() - start:.0f} s: {out}/table.md, {out}/demo.mp4, {out}/score.json")
    return {"table": table, "record": record}


def film(cfg: DemoConfig, out: Path) -> dict:
    spec = get_suite(cfg.suite)[cfg.video_route]
    env = gym.make("CatUrban-Student-v0", render_mode="rgb_array", traffic=spec.traffic, preset=cfg.preset)
    agent = load_agent("expert")
    obs, info = env.reset(seed=cfg.seed, options={"route": spec.build_route(), "weather": spec.weather, "scenarios": spec.scenarios})
    agent.reset(env)
    video = VideoWriter(out / "demo.mp4", fps=env.metadata["render_fps"], scale=1 if cfg.preset == "paper" else 2)
    record = None
    print(f"demo: filming the expert on {spec.name} ({info['route_length_m']:.0f} m, {spec.weather}, "
          f"{info['num_vehicles']} vehicles, {info['num_pedestrians']} pedestrians)")
    with tqdm(total=cfg.max_steps, desc="driving", unit="tick") as bar:
        for _ in range(cfg.max_steps):
            video.write(env.render())
            obs, reward, terminated, truncated, info = env.step(agent.act(env, obs))
            bar.update(1)
            bar.set_postfix(rc=f"{info['route_completion']:.0f}%", infractions=len(info["infractions"]))
            if terminated or truncated:
                record = info.get("score")
                break
    if record is None:
        record = env.unwrapped.score_record(status="timeout")
        record["note"] = f"stopped by the demo after {cfg.max_steps} ticks"
    path = video.close()
    env.close()
    (out / "score.json").write_text(json.dumps(record, indent=2))
    print(f"filmed route: DS {record['ds']:.1f}  RC {record['rc']:.1f}  IS {record['is']:.2f}  status {record['status']}  "
          f"infractions {[r['kind'] for r in record['infractions']]}; video {path} ({video.frames} frames)")
    return record
