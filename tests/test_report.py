"""The report: a purpose-built unsafe site is found, the page shows every figure."""

import json
import subprocess

import pandas as pd
import pytest
from browser import CHROMIUM, FLAGS, NO_CHROMIUM
from campaign_files import NORTH_SHORE, purpose_built, tiny_campaign, unfinished_copy
from clirun import run_cli

from verify.cli import main
from verify.engine.campaign import load_campaign
from verify.engine.results import read_manifest
from verify.engine.runner import run_campaign


def test_a_heading_straight_at_the_shore_makes_exactly_that_site_unsafe(tmp_path, capsys):
    c = purpose_built(
        tmp_path,
        "shore ahead",
        start=(500, 1000),
        target=(3800, 1000),
        headings=(90, 60),
        wind_from=270,
        land=NORTH_SHORE,
        n=64,
        horizon=1800.0,
        area="0.0, 0.0, 4000.0, 3000.0",
        site_name="open water",
        extra_sites=[("straight at the shore", (2500.0, 1000.0), (0.0, 30.0))],
    )
    run_campaign(load_campaign(c), tmp_path / "out", quiet=True)
    code, out, err = run_cli(["report", tmp_path / "out"], capsys)
    assert code == 0, err
    sites = pd.read_parquet(tmp_path / "out" / "sites.parquet")
    verdict = dict(zip(sites["name"], sites["verdict"], strict=True))
    assert verdict["straight at the shore"] == "unsafe"
    assert verdict["open water"] != "unsafe"
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["verdict"] == "unsafe" and summary["unsafe_sites"] == ["straight at the shore"]


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    c = tiny_campaign(d / "c", [("horizon_s = 900.0", "horizon_s = 600.0")])
    run_campaign(load_campaign(c, scenarios=256, chunk_size=256), d / "out", quiet=True)
    main_args = ["report", str(d / "out")]
    with pytest.raises(SystemExit) as e:
        main(main_args)
    assert e.value.code == 0
    return d / "out"


def test_report_writes_page_figures_and_summaries(reported):
    out = reported
    html = (out / "report" / "index.html").read_text()
    images = [p for p in (out / "report").glob("*.png")]
    assert len(images) == 7 and all(p.stat().st_size > 20_000 for p in images)
    for img in images:
        assert f'src="{img.name}"' in html  # relative: opens offline from the folder
    assert html.index("Verdict") < html.index("<h2>Figures</h2>") < html.index("Campaign settings")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenarios"] == 256 and len(summary["sites"]) == 3
    total = sum(r["count"] for r in summary["outcomes"].values())
    assert total == 256
    sectors = summary["success_by_sector"]
    assert len(sectors) == 12 and sum(x["n"] for x in sectors) == 256
    for x in sectors:  # every outcome per sector, with bounds around the rate
        assert sum(o["count"] for o in x["outcomes"].values()) == x["n"]
        assert all(o["lower"] <= o["rate"] <= o["upper"] for o in x["outcomes"].values())
    assert summary["mission_sha256"] == read_manifest(out)["mission"]["sha256"]
    md = (out / "summary.md").read_text()
    assert "| outcome | count |" in md and summary["verdict"].upper() in md


@pytest.mark.skipif(CHROMIUM is None, reason=NO_CHROMIUM)
def test_page_renders_in_headless_chromium_with_every_image(reported, tmp_path):
    url = (reported / "report" / "index.html").as_uri()
    flags = [
        "--headless",
        *FLAGS,
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=10000",
    ]
    dom = subprocess.run(
        [CHROMIUM, *flags, "--dump-dom", url], capture_output=True, text=True, timeout=120
    ).stdout
    assert 'data-images="7"' in dom and 'data-loaded="7"' in dom, dom[:300]


def test_report_refuses_an_unfinished_campaign(reported, tmp_path, capsys):
    copy = unfinished_copy(reported, tmp_path / "copy")
    code, _, err = run_cli(["report", copy], capsys)
    assert code == 2 and "not finished" in err and len(err.strip().splitlines()) == 1
