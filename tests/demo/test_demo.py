"""``macro demo`` end to end on a tiny configuration: every stage runs and the report is complete."""

from pathlib import Path

from click.testing import CliRunner

import macro_demo
from macro_demo import DemoConfig, _to_html


def test_tiny_demo_runs_every_stage_and_writes_the_report(tmp_path):
    cfg = DemoConfig(out=tmp_path / "demo", workers=1, train_specimens=("rib-01", "rib-02"), holdout="rib-02",
                     trial_specimens=("rib-04",), skull=None, every=20, random_runs=1, observer_epochs=1,
                     policy_steps=50)
    lines = []
    report = macro_demo.run(cfg, say=lines.append)
    text = report.read_text()
    assert [ln.split("]")[0] for ln in lines if ln.startswith("[")] == ["[1/6", "[2/6", "[3/6", "[4/6", "[5/6"]
    for heading in ("## Data", "## Temperature observer", "## Policy", "## Closed loop on unseen ribs"):
        assert heading in text
    assert "held-out rib-02" in text and "| max_force |" in text and "Thermal bound" in text
    assert text.count("| max_force |") == 2 and "Against the paper's constant" in text  # both baselines
    for img in [ln[ln.index("(") + 1:-1] for ln in text.splitlines() if ln.startswith("![")]:
        assert (report.parent / img).is_file(), img
    html = report.with_suffix(".html").read_text()
    assert html.startswith("<!doctype html>") and "<table>" in html and "<img" in html
    # a second run keeps every stage's results and only rebuilds the report
    before = (cfg.out / "models" / "observer" / "model.safetensors").stat().st_mtime_ns
    macro_demo.run(cfg, say=lambda s: None)
    assert (cfg.out / "models" / "observer" / "model.safetensors").stat().st_mtime_ns == before


def test_html_of_a_small_markdown_page():
    page = _to_html("# T\n\n- a <b>\n\n| x | y |\n|---|---|\n| 1 | 2 |\n\n![f](figures/f.png)\n```\ncode\n```")
    assert "<h1>T</h1>" in page and "<li>a &lt;b&gt;</li>" in page
    assert "<th>x</th><th>y</th>" in page and "<td>1</td><td>2</td>" in page
    assert '<img src="figures/f.png"' in page and "<pre>" in page and "code" in page


def test_demo_help_shows_an_example():
    from macro_cli import main

    r = CliRunner().invoke(main, ["demo", "--help"])
    assert r.exit_code == 0 and "macro demo --out" in r.output
    assert Path(macro_demo.__file__).name == "macro_demo.py"
