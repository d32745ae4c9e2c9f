"""``cat-gym report``: the page holds every table and figure, and renders in a headless browser."""

import json
import re
import shutil
import subprocess

import pytest

from cat_gym.benchmark.report import ReportConfig, build_report


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    run = tmp / "rl"
    run.mkdir()
    curve = [{"steps": s, "ds": d, "rc": r, "is": i} for s, d, r, i in ((100000, 1.1, 8.1, 0.17), (200000, 6.0, 20.0, 0.4))]
    (run / "curve.json").write_text(json.dumps({"command": "cat-gym train rl --out runs/rl_expert", "curve": curve}))
    teacher = tmp / "teacher"
    teacher.mkdir()
    history = [{"epoch": e, "train_total": 1.0 / e, "val_loss_total": 1.1 / e, "val_ade_m": 0.8 / e} for e in (1, 2, 3)]
    (teacher / "history.json").write_text(json.dumps(history))
    return build_report(ReportConfig(out=str(tmp / "site"), video=False, rl_run=str(run), train_runs=f"{teacher},{tmp / 'absent'}"),
                        progress=False)


def test_the_page_holds_every_table_figure_and_command(page):
    text = page.read_text()
    for table in ("table1", "table2", "table3", "table5", "table6"):
        assert f"<h2 id='{table}'>" in text and f"cat-gym paper {table}" in text
    assert "Expert (privileged rules)" in text and "Missing rows" in text
    images = re.findall(r"<img src='([^']+)'", text)
    # feature_maps.png: the teacher's first distilled map beside the shipped CaT student's (no ablation run exists here)
    assert set(images) == {"figures/bev_channels.png", "figures/ds_bars.png", "figures/rl_expert_curve.png", "figures/training_curves.png",
                           "figures/feature_maps.png"}
    assert "policies/checkpoints/cat_cpu.pt" in text
    for src in images:
        assert (page.parent / src).stat().st_size > 5000
    assert "cat-gym evaluate --agent expert --suite longest6 --repetitions 3" in text
    assert "http" not in text  # everything lies beside the page


def test_without_a_run_the_rl_curve_is_the_shipped_one(tmp_path):
    from cat_gym.benchmark.report import RL_CURVE, figure_rl_curve

    caption = figure_rl_curve(tmp_path / "curve.png", tmp_path / "no_run")
    shipped = json.loads(RL_CURVE.read_text())
    assert caption.endswith("results/rl_expert/curve.json).") and shipped["commands"][0] in caption
    assert (tmp_path / "curve.png").stat().st_size > 5000


def test_an_agent_is_filmed_and_one_without_its_checkpoint_is_left_out(tmp_path, monkeypatch):
    from cat_gym.benchmark.report import film_agent

    caption = film_agent("route_follower", tmp_path / "follower.mp4", ticks=30)
    assert caption.startswith("route_follower on quick/0001") and (tmp_path / "follower.mp4").stat().st_size > 10000
    import baselines.rl_expert.agent as rl_agent

    monkeypatch.setattr(rl_agent, "SHIPPED_CHECKPOINT", tmp_path / "none.zip")
    assert film_agent("rl_expert", tmp_path / "rl.mp4", ticks=30) is None and not (tmp_path / "rl.mp4").exists()
    # a camera agent, filmed with its cameras above the BEV: the shipped CaT student
    caption = film_agent("cat", tmp_path / "cat.mp4", ticks=10)
    assert caption.startswith("cat on quick/0001") and (tmp_path / "cat.mp4").stat().st_size > 10000


def test_the_page_renders_in_headless_chromium(page):
    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium)")
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000", "--dump-dom",
                          page.as_uri()], capture_output=True, text=True, timeout=120).stdout
    assert 'data-images="5"' in dom and 'data-images-loaded="true"' in dom
    assert dom.count("<table>") == 5 and "Expert (privileged rules)" in dom
