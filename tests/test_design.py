"""design and repair: a mission from nothing that passes its gate on a fresh seed, a
seeded defect that repair fixes, and every bad input refused before anything is written.

The campaigns are the tiny bay's with winds from the western half (the bay runs west to
east, so no head winds: a test-sized search can get there), a fair horizon, and a gate
set for 64 validation scenarios.
"""

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from tests.campaign_files import tiny_campaign
from tests.clirun import run_cli
from verify.missions.mission import load_mission

BUDGET = "2.5"  # minutes
# design's search, cut by its budget before it has tried every controller setting, can
# miss the gate (a clean-clone CI beside other work, 4 minutes: 81 % arrival after 3.4
# minutes of search, under the gate's 80 % lower bound); with room it stops when nothing
# is left to try (2.4 minutes beside another test on this 2-core machine), and the
# result no longer depends on the load
DESIGN_BUDGET = "6"
EASY = [
    ("horizon_s = 900.0", 'horizon_s = "auto"\nhorizon_factor = 4.0\nhorizon_max_s = 3600.0'),
    ("scenarios = 200", "scenarios = 64"),
    ("chunk_size = 100", "chunk_size = 64"),
    ("from_deg = [0.0, 360.0]", "from_deg = [200.0, 340.0]"),
    (
        "outage_mean_s = 5.0",
        "outage_mean_s = 5.0\n\n[gate]\nmin_success = 0.8\nmax_collision = 0.1",
    ),
]


def _no_sites(text: str) -> str:
    return text[: text.index("[[sites]]")]


def _blank_campaign(folder, edits=EASY):
    c = tiny_campaign(folder, edits)
    m = folder / "mission.toml"
    m.write_text(_no_sites(m.read_text()))
    return c


def test_design_turns_a_mission_without_sites_into_one_that_passes(tmp_path, capsys):
    c = _blank_campaign(tmp_path / "in")
    out = tmp_path / "designed"
    code, stdout, err = run_cli(
        ["design", c, "--out", out, "--budget-minutes", DESIGN_BUDGET], capsys
    )
    assert code == 0, stdout + err
    assert "design: start" in err and "min left" in err  # progress on stderr
    report = json.loads((out / "design.json").read_text())
    # judged on a seed the search never used
    assert report["validation_seed"] != report["search_seed"]
    assert report["validation"]["gate"]["pass"]
    assert report["scenario_runs"] > report["training_scenarios"]  # the engine was in the loop
    text = (out / "mission.toml").read_text()
    assert text.count("[[sites]]") == report["sites"] >= 3
    assert "# " in text.split("[[sites]]")[1]  # a comment per site
    # an ordinary mission: it checks, and its campaign reproduces the validation exactly
    assert run_cli(["mission", "check", out / "mission.toml"], capsys)[0] == 0
    assert (out / "island.geojson").exists()
    again = tmp_path / "again"
    assert run_cli(["run", out / "campaign.toml", "--out", again, "--quiet"], capsys)[0] == 0
    a = pd.read_parquet(out / "validation" / "scenarios").sort_values("scenario_id")
    b = pd.read_parquet(again / "scenarios").sort_values("scenario_id")
    assert a["outcome"].tolist() == b["outcome"].tolist()
    assert (out / "validation" / "report" / "index.html").exists()


FIXTURE = Path(__file__).parent / "fixtures" / "tiny_designed"
# a designed tiny-bay mission (sailverify design, westerly winds) and the defect seeded in
# it: the site just north of the rock steers its boats south onto the rock
GOOD = 'name = "D22"\npoint = [870.0, 660.0]\nheadings_deg = [40.0, 330.0, 0.0]'
DEFECT = GOOD.replace("[40.0, 330.0, 0.0]", "[180.0, 160.0, 200.0]")


def test_repair_fixes_a_seeded_defect(tmp_path, capsys):
    c = tiny_campaign(tmp_path / "in", EASY)
    text = (FIXTURE / "mission.toml").read_text()
    assert GOOD in text
    # every site its own margin, the controller's default (so the same boats), which the
    # kept sites must keep: repair used to drop every margin_m of its input
    text = re.sub(r"(?m)^(headings_deg = .*)$", r"\1\nmargin_m = 15.0", text)
    # and shore guards that never act: the repaired mission's new lists get guards made for
    # them, its kept ones keep theirs
    text = re.sub(
        r"(?m)^(headings_deg = \[[^,\]]*,[^,\]]*,[^,\]]*\])$",
        r"\1\nguard_deg = [0.0, 0.0, 0.0]\nguard_m = [inf, inf, inf]",
        text,
    )
    (tmp_path / "in" / "mission.toml").write_text(text.replace(GOOD, DEFECT))
    out = tmp_path / "repaired"
    code, stdout, err = run_cli(["repair", c, "--out", out, "--budget-minutes", BUDGET], capsys)
    assert code == 0, stdout + err
    report = json.loads((out / "design.json").read_text())
    before = pd.read_parquet(out / "before" / "sites.parquet").set_index("name")
    after = pd.read_parquet(out / "validation" / "sites.parquet").set_index("name")
    assert before.loc["D22", "verdict"] == "unsafe"
    # 64 scenarios cannot show a failure rate under 1 % ("ok"); no failure is what they can
    assert after.loc["D22", "verdict"] != "unsafe"
    assert after.loc["D22", "failures"] == 0
    changed = {ch["site"]: ch["change"] for ch in report["changes"]}
    assert changed["D22"].startswith("headings [180, 160, 200] ->")
    assert "D22: headings" in err  # printed site by site
    # the other sites whose figures did not move are one line of counts, not a line each
    assert "other sites unchanged, their verdicts as before (" in err
    for line in err.splitlines():
        if ": unchanged; failures " in line:
            was, now = line.split("failures ", 1)[1].split(" after")[0].split(" before, ")
            assert was != now, line
    # its headings into the rock were replaced before the search (safe ones in their place)
    assert "repair: D22: [180, 160, 200] -> " in err and "a heading that can reach land" in err
    # the sites that were fine are kept as they were
    kept = [name for name, ch in changed.items() if ch == "unchanged"]
    assert len(kept) >= 50
    sites = {s.name: s for s in load_mission(out / "mission.toml").sites}
    assert all(sites[name].margin_m == 15.0 for name in kept)
    assert sites["D22"].margin_m is None  # chosen for headings it no longer has
    from verify.design.guard import guard_keys
    from verify.missions.mission import compile_mission

    # the kept sites keep the guards they had (these never act, so none is written); the
    # changed lists get guards made for them, the ones the search judged them with
    want = guard_keys(compile_mission(load_mission(out / "mission.toml")))["guard_m"]
    for (name, site), g in zip(sites.items(), want, strict=True):
        made = None if g is None else tuple(g)
        assert site.guard_m == (None if name in kept else made), name
    assert sum(site.guard_m is not None for site in sites.values()) >= 1
    # the same fresh seed before and after, never the search's
    b = json.loads((out / "before" / "manifest.json").read_text())["seed"]
    v = json.loads((out / "validation" / "manifest.json").read_text())["seed"]
    assert b == v == report["validation_seed"] != report["search_seed"]
    count = lambda d: json.loads((out / d / "summary.json").read_text())["outcomes"]  # noqa: E731
    assert count("validation")["collision"]["count"] < count("before")["collision"]["count"]


ENCLOSED = {  # a ring of land round the target: water inside, no way in
    "type": "Polygon",
    "coordinates": [
        [[1600, 500], [2000, 500], [2000, 900], [1600, 900], [1600, 500]],
        [[1700, 600], [1900, 600], [1900, 800], [1700, 800], [1700, 600]],
    ],
}


@pytest.mark.parametrize(
    "case, field",
    [
        ("no water path", "target"),
        ("start on land", "start.point"),
        ("target outside", "target.point"),
        ("budget 0", "--budget-minutes"),
        ("budget negative", "--budget-minutes"),
        ("unknown option", "--frobnicate"),
        ("same seed", "--seed"),
        ("short horizon", "campaign.horizon_max_s"),
    ],
)
@pytest.mark.parametrize("command", ["design", "repair"])
def test_bad_input_is_one_line_and_nothing_is_written(tmp_path, capsys, case, field, command):
    folder = tmp_path / "in"
    edits, mission_edits, extra = list(EASY), [], []
    if case == "no water path":
        mission_edits = [("point = [1650.0, 700.0]", "point = [1500.0, 700.0]")]
    elif case == "start on land":
        mission_edits = [("point = [200.0, 600.0]", "point = [1000.0, 500.0]")]
    elif case == "target outside":
        mission_edits = [("point = [1800.0, 700.0]", "point = [2500.0, 700.0]")]
    elif case == "budget 0":
        extra = ["--budget-minutes", "0"]
    elif case == "budget negative":
        extra = ["--budget-minutes", "-3"]
    elif case == "unknown option":
        extra = ["--frobnicate"]
    elif case == "same seed":
        extra = ["--seed", "7"]  # the campaign's own
    elif case == "short horizon":
        edits[0] = (edits[0][0], 'horizon_s = "auto"\nhorizon_factor = 4.0\nhorizon_max_s = 300.0')
    c = tiny_campaign(folder, edits, mission_edits)
    if case == "no water path":
        (folder / "island.geojson").write_text(json.dumps(ENCLOSED))
    out = tmp_path / "out"
    code, _, err = run_cli([command, c, "--out", out, *extra], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("sailverify: error: ")
    assert f": {field}: " in err, err
    assert not out.exists()


def test_a_mission_without_sites_is_for_design_only(tmp_path, capsys):
    c = _blank_campaign(tmp_path / "in")
    check = ["mission", "check", tmp_path / "in" / "mission.toml"]
    for args in (check, ["run", c, "--out", tmp_path / "o"]):
        code, _, err = run_cli(args, capsys)
        assert code == 2 and err.count("\n") == 1
        assert "sites" in err and "sailverify design" in err
    assert not (tmp_path / "o").exists()


def test_a_cell_hemmed_in_by_land_still_gets_heading_lists():
    """Where fewer than three safe headings are far enough apart (found designing an
    unseen part of the Brest coast), the lists come from all headings, danger weighed."""
    import numpy as np

    from verify.design.layout import HEADING_STEP_DEG, HeadingScores, best_lists

    h = np.arange(0.0, 360.0, HEADING_STEP_DEG)
    safe = np.where((h == 90.0) | (h == 100.0), 1.0, 0.0)  # two safe, 10 degrees apart
    winds = np.arange(0.0, 360.0, 5.0)
    off = np.abs((h[:, None] - winds[None, :] + 180.0) % 360.0 - 180.0)
    worth = np.cos(np.radians(h - 90.0))[:, None] - 10.0 * (1.0 - safe[:, None]) + 0.0 * winds
    lists, w = best_lists(HeadingScores(h, safe, np.zeros_like(h), off > 30.0, worth), n=4)
    assert len(lists) == 4 and lists.shape[1] == 3
    assert lists[0][0] in (90.0, 100.0)  # the safe way out is tried first
    assert np.all(np.diff(w) <= 0)


def _scores(safe=None, worth=None):
    """`HeadingScores` on the 10 degree candidates in open water (the no-go zone 30 deg
    each side of the wind): ``safe`` and ``worth`` per heading, by default all safe and
    worth the progress toward a target due east. Also the wind grid."""
    import numpy as np

    from verify.design.layout import HEADING_STEP_DEG, HeadingScores

    h = np.arange(0.0, 360.0, HEADING_STEP_DEG)
    winds = np.arange(0.0, 360.0, 5.0)
    off = np.abs((h[:, None] - winds[None, :] + 180.0) % 360.0 - 180.0)
    safe = np.ones_like(h) if safe is None else safe
    worth = np.cos(np.radians(h - 90.0)) if worth is None else worth
    return HeadingScores(h, safe, np.zeros_like(h), off > 30.0, worth[:, None] + 0.0 * winds), winds


def _every_list(hs):
    """Every ordered list of three candidates at least 30 deg apart ([T, 3] indices), by
    brute force, and each one's worth."""
    import numpy as np

    from verify.design.layout import HEADING_STEP_DEG, list_worth

    n = len(hs.headings_deg)
    every = np.array(np.meshgrid(*[np.arange(n)] * 3, indexing="ij")).reshape(3, -1).T
    gap = np.abs((every[:, :, None] - every[:, None, :] + n // 2) % n - n // 2)
    apart = every[
        np.all(np.where(~np.eye(3, dtype=bool), gap * HEADING_STEP_DEG >= 30.0, True), axis=(1, 2))
    ]
    return apart, list_worth(hs, apart)


def test_the_candidate_lists_of_a_site_steer_differently():
    """The search tries a site's other lists on the engine: lists that differ by a heading
    step here and there steer alike in nearly every wind and would waste its runs."""
    from verify.design.layout import DISTINCT_DEG, DISTINCT_WINDS, best_lists

    hs, winds = _scores()
    lists, w = best_lists(hs, n=6)

    def steered(lst):  # the first sailable heading in each wind, by hand
        return [
            next((b for b in lst if abs((b - wd + 180) % 360 - 180) > 30.0), None) for wd in winds
        ]

    def unlike(a, b):
        return sum(
            (x is None) != (y is None)
            or (x is not None and y is not None and abs((x - y + 180) % 360 - 180) >= DISTINCT_DEG)
            for x, y in zip(a, b, strict=True)
        )

    runs = [steered(lst) for lst in lists]
    assert len(lists) == 6
    for k in range(1, 6):
        assert all(unlike(runs[k], runs[j]) >= DISTINCT_WINDS for j in range(k))
    # the first is still the best list there is
    assert w[0] == pytest.approx(_every_list(hs)[1].max())


def test_a_list_whose_every_heading_is_safe_comes_before_a_better_one_that_is_not():
    """A cell whose shore lies north: the headings toward it are safe from 60 % of the
    cell and are worth the most in the winds where they are the first sailable ones; a
    boat can end on any heading of its list, so the first option lists only safe ones."""
    import numpy as np

    from verify.design.layout import HEADING_STEP_DEG, SAFE_LISTED, best_lists

    h = np.arange(0.0, 360.0, HEADING_STEP_DEG)
    north = np.abs((h + 180.0) % 360.0 - 180.0) <= 30.0
    safe = np.where(north, 0.6, 1.0)
    hs, _ = _scores(safe, np.where(north, 2.0, np.cos(np.radians(h - 90.0))))
    lists, w = best_lists(hs, n=6)
    index = (lists / HEADING_STEP_DEG).astype(int)
    assert len(lists) == 6 and all(safe[row].min() >= SAFE_LISTED for row in index)
    # by worth alone a list with a heading toward the shore would have come first
    every, worth = _every_list(hs)
    assert safe[every[np.argmax(worth)]].min() < SAFE_LISTED
    assert w[0] < worth.max()


def test_a_heading_that_can_reach_the_shore_is_replaced_in_its_place_by_the_best_safe_one():
    """A cell whose shore lies north: the list [90, 200, 0] ends on a heading safe from 60
    % of the cell (a boat can end on any heading, and the course check passes one that
    makes way all the way to the shore). It becomes [90, 200, X]: the first two kept, X
    safe, 30 deg or more from them, every wind still with a sailable heading, and the
    best such X by the list's worth (found here by brute force); a list of safe headings,
    and one whose unsafe heading no safe one can replace, stay as they are."""
    import numpy as np

    from verify.design.layout import HEADING_STEP_DEG, SAFE_LISTED, list_worth, safer_list

    h = np.arange(0.0, 360.0, HEADING_STEP_DEG)
    north = np.abs((h + 180.0) % 360.0 - 180.0) <= 30.0
    safe = np.where(north, 0.6, 1.0)
    hs, _ = _scores(safe)
    out = safer_list(hs, [90.0, 200.0, 0.0])
    assert out[:2] == [90.0, 200.0] and safe[int(out[2] / HEADING_STEP_DEG)] >= SAFE_LISTED
    assert hs.sailable[[9, 20, int(out[2] / HEADING_STEP_DEG)]].any(axis=0).all()
    fits = [
        c
        for c in range(len(h))
        if safe[c] >= SAFE_LISTED
        and min(abs((h[c] - 90.0 + 180) % 360 - 180), abs((h[c] - 200.0 + 180) % 360 - 180)) >= 30
        and hs.sailable[[9, 20, c]].any(axis=0).all()
    ]
    worth = list_worth(hs, np.array([[9, 20, c] for c in fits]))
    assert out[2] == h[fits[int(np.argmax(worth))]]
    assert safer_list(hs, [90.0, 200.0, 320.0]) == [90.0, 200.0, 320.0]
    hemmed, _ = _scores(np.where(h == 0.0, 0.6, 0.0))  # nothing safe to put in its place
    assert safer_list(hemmed, [90.0, 200.0, 0.0]) == [90.0, 200.0, 0.0]


def test_a_list_with_a_sailable_heading_in_every_wind_comes_first():
    """The paper's headings are "spread wider than the no-go angle": a list whose
    headings all lie within one no-go zone's width leaves a boat in irons in a wind
    between them, though by worth it may be the best (here, headings 60 to 120 are worth
    far more than any other, as in a cove open to one side: a list of them loses only
    the wind from 90, where it has no sailable heading)."""
    import numpy as np

    from verify.design.layout import HEADING_STEP_DEG, best_lists

    h = np.arange(0.0, 360.0, HEADING_STEP_DEG)
    hs, _ = _scores(worth=np.where((h >= 60.0) & (h <= 120.0), 1.0, -20.0))
    lists, _ = best_lists(hs, n=6)
    index = (lists / HEADING_STEP_DEG).astype(int)
    assert all(hs.sailable[row].any(axis=0).all() for row in index)
    # by worth alone a list that leaves a wind without a sailable heading came first
    every, worth = _every_list(hs)
    assert not hs.sailable[every[np.argmax(worth)]].any(axis=0).all()


def test_design_chooses_anew_a_kept_list_that_leaves_a_wind_without_a_sailable_heading(
    tmp_path,
):
    """An input mission's lists are design's starting point, except one the audit fails:
    headings 40, 60 and 80 all lie within 30 deg of a wind from 50 to 70 (the Brest
    mission shipped until 2026-12-18 kept a list like that, [40, 10, 70], from a design
    made before lists covering every wind came first)."""
    import numpy as np

    from verify.design.command import input_lists
    from verify.design.layout import unsailable_winds
    from verify.missions.mission import load_mission

    assert unsailable_winds([40.0, 60.0, 80.0], 30.0).tolist() == list(range(50, 71))
    assert unsailable_winds([0.0, 120.0, 240.0], 30.0).size == 0
    text = (FIXTURE / "mission.toml").read_text()
    (tmp_path / "mission.toml").write_text(
        text.replace(GOOD, GOOD.replace("330.0, 0.0", "60.0, 80.0"))
    )
    (tmp_path / "island.geojson").write_text((FIXTURE / "island.geojson").read_text())
    m = load_mission(tmp_path / "mission.toml")
    lists, replaced = input_lists(m, 30.0)
    names = [s.name for s in m.sites]
    assert [names[k] for k in replaced] == ["D22"]
    assert lists[names.index("D22")] is None
    kept = [np.asarray(s.headings_deg).tolist() for s in m.sites]
    assert all(a == b for a, b in zip(lists, kept, strict=True) if a is not None)


def test_a_kept_site_keeps_the_reason_its_mission_file_gave_it(tmp_path):
    """A second design keeps the first one's sites: their comments (why each is there)
    carry over, once, rather than all turning into "kept from the input mission"."""
    from verify.design.mission_file import kept_reasons

    text = (FIXTURE / "mission.toml").read_text()
    text = text.replace("# 242 m (shore-weighted) from the target\n", "")
    text = text.replace(
        "# 522 m (shore-weighted)", "# kept from the input mission: 522 m (shore-weighted)"
    )
    (tmp_path / "mission.toml").write_text(text)
    why = kept_reasons(tmp_path / "mission.toml", ["D2", "D1", "D3", "D4", "nowhere"])
    assert why == [
        "kept from the input mission: 102 m (shore-weighted) from the target",
        "kept from the input mission: at the target: its cell sends boats that miss the "
        "circle back",
        "kept from the input mission",
        "kept from the input mission: 522 m (shore-weighted) from the target",
        "kept from the input mission",
    ]


class _FakeJudge:
    """The search's judge without the engine: a lane's cost is ``cost_of(its controller
    settings)``; every batch takes ``delay`` seconds, however many lanes it has."""

    n = 128  # four plans to a batch (MAX_LANES 512)
    weights = None

    def __init__(self, cost_of, delay=0.0):
        from types import SimpleNamespace

        from model.controller import ControllerParams

        self.cm = SimpleNamespace(mission=SimpleNamespace(controller=ControllerParams()))
        self.cost_of, self.delay = cost_of, delay
        self.evaluations = 0
        self.seen = []  # the controller settings run
        self.starts = []  # time.monotonic() at which each batch began

    @property
    def batches(self) -> int:
        return len(self.starts)

    def run(self, tables, scenarios, controller):
        import time

        import numpy as np

        self.starts.append(time.monotonic())
        time.sleep(self.delay)
        self.evaluations += len(scenarios)
        self.seen += [c for c in controller if c not in self.seen]
        return {"cost": np.array([self.cost_of(c) for c in controller], float)}

    def lane_cost(self, res):
        return res["cost"]


def _one_site_search(monkeypatch, tries, judge, budget_s=60.0):
    import time

    import numpy as np

    from verify.design import mission_file
    from verify.design import search as S

    monkeypatch.setattr(S, "CONTROLLER_TRIES", tries)
    monkeypatch.setattr(mission_file, "compiled", lambda cm, sites, controller: cm)
    plan = S.Plan(np.zeros((1, 2)), [[[0.0, 90.0]]], np.zeros(1, int), ["x"], np.zeros(1, bool))
    return plan, S.Search(judge, None, time.monotonic() + budget_s, log=lambda s: None)


def _controller_round_of_many_tries(monkeypatch, batches: int, delay: float, budget_s: float):
    """(seconds, when each batch began in seconds from the search's start) of a
    controller round with more tries than its budget holds: settings that need no
    geometry (a margin try needs the mission's), each batch ``delay`` seconds, none
    helps."""
    import time

    from verify.design.search import MAX_LANES

    per_batch = MAX_LANES // _FakeJudge.n
    tries = tuple({"rudder_gain": 1.0 + k / 100} for k in range(batches * per_batch))
    judge = _FakeJudge(lambda c: 1.0, delay=delay)
    plan, search = _one_site_search(monkeypatch, tries, judge, budget_s=budget_s)
    t0 = time.monotonic()
    search._controller_round(plan)
    return time.monotonic() - t0, [t - search.started for t in judge.starts]


def test_the_search_starts_no_round_that_would_carry_it_past_its_deadline(monkeypatch):
    seconds, starts = _controller_round_of_many_tries(monkeypatch, 10, 0.3, 0.75)
    # two batches fit (0.6 s); a third would end at 0.9 s: it is not started (before, it
    # was, and the search ended 0.15 s late)
    assert seconds < 0.75
    assert len(starts) == 2


def test_the_controller_round_leaves_the_headings_their_share_of_the_budget(monkeypatch):
    """With more tries than the budget holds, the controller's round starts no batch past
    ``controller_share`` of it (a 15-minute design of a 145-site coast once spent all of
    it on four batches of controller tries and never judged a heading)."""
    seconds, starts = _controller_round_of_many_tries(monkeypatch, 40, 0.2, 4.0)
    # batches of 0.2 s: the last one starts before 2 s (half the budget) and the round
    # ends soon after, 11 batches at most; without the share, 19 until the deadline. The
    # starts, not the round's length, are what the share bounds (on a loaded machine a
    # batch of 0.2 s takes longer, and the round with it)
    assert starts[-1] < 0.5 * 4.0
    assert seconds < 0.5 * 4.0 + 3 * 0.2
    assert 5 <= len(starts) <= 11


def test_a_try_that_helps_only_beside_a_later_one_gets_a_second_chance(monkeypatch):
    """Coordinate descent over the controller's settings: a try judged (and not kept)
    before another was kept is judged again on top of it, once."""

    def cost(c):  # the sheet minimum helps only with the rudder gain, which comes last
        gain = c.get("rudder_gain") == 4.0
        return 5.0 - 2.0 * gain - 1.0 * (gain and c.get("sheet_min") == 0.5)

    tries = (
        {"sheet_min": 0.5},
        {"check_grace": 60.0},
        {"check_window": 20.0},
        {"rudder_gain": 4.0},
    )
    judge = _FakeJudge(cost)  # the first batch: the plan and the first three tries
    plan, search = _one_site_search(monkeypatch, tries, judge)
    best, out, _ = search._controller_round(plan)
    assert best.controller == {"rudder_gain": 4.0, "sheet_min": 0.5}
    assert list(out) == [2.0] * judge.n
    # the three were tried again on top of it, each once, and nothing more
    on_top = {tuple(sorted(c.items())) for c in judge.seen if c.get("rudder_gain") == 4.0}
    assert len(on_top) == 4


class _PilotJudge(_FakeJudge):
    """A `_FakeJudge` whose costs change once it runs the pilot (`Search.focus_on`): the
    training scenarios and the pilot's may disagree about a setting."""

    campaign = None

    def __init__(self, cost_of, pilot_cost_of):
        from types import SimpleNamespace

        super().__init__(cost_of)
        self.pilot_cost_of, self.cols, self.piloting = pilot_cost_of, None, False
        self.campaign = SimpleNamespace(seed=1)

    def run(self, tables, scenarios, controller):
        import numpy as np

        res = super().run(tables, scenarios, controller)
        if self.piloting:
            res["cost"] = np.array([self.pilot_cost_of(c) for c in controller], float)
        res["outcome"] = np.where(res["cost"] > 3.0, "timeout", "reached")
        res["end_time_s"] = np.ones(len(controller))
        return res

    def focus(self, rows, weights):
        self.n = len(rows)


@pytest.mark.parametrize("pilot_likes_it", [False, True])
def test_the_pilot_undoes_the_controller_rounds_last_setting_when_it_costs_more_there(
    monkeypatch, pilot_likes_it
):
    """The controller round keeps a setting for a gain on 96 scenarios; the pilot's 512,
    run side by side with and without the last setting it kept, decide whether it stays
    (a Solent design kept keep_heading for a training gain and collided in 5 % of its
    validation runs). A round that kept only one setting has no rival: nothing to undo."""
    from verify.engine import campaign as C

    def training(c):  # rudder gain 4 helps, then the sheet minimum helps a little more
        return 5.0 - 2.0 * (c.get("rudder_gain") == 4.0) - 1.0 * (c.get("sheet_min") == 0.5)

    def pilot(c):  # on the pilot the sheet minimum costs more, unless it does not
        sheet = c.get("sheet_min") == 0.5
        return 5.0 - 2.0 * (c.get("rudder_gain") == 4.0) + (-0.5 if pilot_likes_it else 1.0) * sheet

    tries = ({"rudder_gain": 4.0}, {"sheet_min": 0.5})
    judge = _PilotJudge(training, pilot)
    # the pilot's columns: its scenarios are the judge's rows from then on
    pilot_cols = lambda c, ids: judge.__dict__.update(n=len(ids), piloting=True)  # noqa: E731
    monkeypatch.setattr(C, "sample_columns", pilot_cols)
    monkeypatch.setattr(_FakeJudge, "n", 4)  # one try to a batch: one after the other
    plan, search = _one_site_search(monkeypatch, tries, judge)
    search.pilot, search.focused_size = 16, 8
    best, _, _ = search._controller_round(plan)
    assert best.controller == {"rudder_gain": 4.0, "sheet_min": 0.5}
    # design.json says what each try scored, the ones not kept too
    tried = [t for r in search.rounds for t in r.get("tries", [])]
    # (both alone in the first batch, then the sheet minimum again on top of the gain)
    assert [t["score"] for t in tried] == [3.0, 4.0, 2.0]
    assert tried[0]["setting"] == "rudder_gain = 4" and "sheet_min_deg" in tried[2]["setting"]
    rival = search._without_last_setting(best)
    assert rival.controller == {"rudder_gain": 4.0}
    chosen, cost, _ = search.focus_on(best, rival)
    want = best if pilot_likes_it else rival
    assert chosen.controller == want.controller
    assert list(cost) == [pilot(want.controller)] * 16
    # one setting kept: no rival
    plan, search = _one_site_search(monkeypatch, tries[:1], _PilotJudge(training, pilot))
    best, _, _ = search._controller_round(plan)
    assert best.controller == {"rudder_gain": 4.0}
    assert search._without_last_setting(best) is None


def test_no_pilot_is_run_when_the_controller_round_has_used_the_budget(monkeypatch):
    """The pilot (512 scenarios) only serves the heading rounds after it: started with
    less time left than the last round took, it carried the search past its budget (a
    6-minute design of an unseen coast searched for 6.9). With time left it runs."""
    import time

    tries = ({"rudder_gain": 2.0},)
    for budget_s, piloted in ((0.25, False), (5.0, True)):
        judge = _FakeJudge(lambda c: 1.0, delay=0.2)
        plan, search = _one_site_search(monkeypatch, tries, judge, budget_s=budget_s)
        search.pilot = 512
        calls = []

        def pilot(p, rival=None, calls=calls, judge=judge):
            calls.append(p)
            res = judge.run(None, [0] * judge.n, [{}])
            return p, res["cost"], res

        monkeypatch.setattr(search, "focus_on", pilot)
        monkeypatch.setattr(search, "training_part", lambda res: (res["cost"], res))
        monkeypatch.setattr(search, "_heading_round", lambda p, c, r, t: (p, c, r, False))
        monkeypatch.setattr(search, "_split", lambda p, c, r: None)
        t0 = time.monotonic()
        search.run(plan)
        assert bool(calls) == piloted
        if not piloted:
            assert time.monotonic() - t0 < budget_s


def test_the_first_heading_round_is_judged_by_the_runs_it_will_make(monkeypatch):
    """A heading round makes more scenario runs than the evaluation before it (a batch of
    alternatives, two trials, the held-out check): with the start evaluation untimed, the
    first round of a 4-minute repair started with 1.6 minutes left and ended 1.2 late. At
    the pace of the last evaluation, a round of that many runs is started only if it
    fits; with the time for it, it runs."""
    import time

    import numpy as np

    from verify.design.search import MAX_LANES

    for budget_s, rounds in ((0.5, 0), (3.0, 1)):
        judge = _FakeJudge(lambda c: 1.0)
        plan, search = _one_site_search(monkeypatch, (), judge, budget_s=budget_s)
        search.tune_controller = False
        pace = 0.2 / judge.n  # seconds a scenario run

        def evaluate(p, judge=judge, pace=pace):
            time.sleep(pace * judge.n)
            judge.evaluations += judge.n
            return np.ones(judge.n), {}

        made = []

        def heading_round(p, c, r, t, judge=judge, pace=pace, made=made):
            runs = MAX_LANES + 2 * judge.n  # as many as the bound: it sleeps that long
            time.sleep(pace * runs)
            judge.evaluations += runs
            made.append(runs)
            return p, c, r, False

        monkeypatch.setattr(search, "evaluate", evaluate)
        monkeypatch.setattr(search, "_heading_round", heading_round)
        monkeypatch.setattr(search, "_split", lambda p, c, r: None)
        t0 = time.monotonic()
        search.run(plan)
        assert len(made) == rounds
        assert time.monotonic() - t0 < budget_s


def test_a_heading_round_that_fits_only_at_its_estimated_pace_is_not_started(monkeypatch):
    """A round's pace varies with what its changes run again (a Kiel Fjord design's first
    heading round, reckoned to fit in the 4.4 minutes left, ended 0.3 minutes late): a
    round is started only where its estimate with `ROUND_SLACK` to spare fits."""
    import time

    from verify.design import search as S

    judge = _FakeJudge(lambda c: 1.0)
    _, search = _one_site_search(monkeypatch, (), judge)
    search._heading_runs = search.last_round_runs = 1000
    search.last_round_s = 10.0  # so the next round is reckoned at 10 s
    between = 0.5 * (1.0 + S.ROUND_SLACK) * 10.0
    search.deadline = time.monotonic() + between
    assert search.time_left(search._heading_runs)  # it would fit at the estimate exactly
    assert not search.time_left(search._round_runs())
    search.deadline = time.monotonic() + 1.1 * S.ROUND_SLACK * 10.0
    assert search.time_left(search._round_runs())


def test_the_first_heading_round_counts_its_slow_sample_and_the_sweeps_check(monkeypatch):
    """The heading rounds train on the pilot's failures, which run to their horizon, and
    a change is then checked on the deterministic sweep: reckoned at the pilot's pace
    alone, the first round of a 15-minute Solent design started with 2.7 minutes left and
    ended 3.6 late. A round that takes twice the pilot's pace and a sweep's run on top
    is started only where all of it fits."""
    import time
    from types import SimpleNamespace

    import numpy as np

    from verify.design.search import MAX_LANES

    pace, sweep_s = 0.1 / _FakeJudge.n, 0.3  # s a pilot run; s the sweep's check
    runs = MAX_LANES + 2 * _FakeJudge.n  # the round's runs (no held-out scenarios)
    round_s = 2 * pace * runs + sweep_s  # 1.64 s; at the pilot's pace alone, 0.67 s
    for budget_s, rounds in ((1.2, 0), (2.5, 1)):
        judge = _FakeJudge(lambda c: 1.0)
        plan, search = _one_site_search(monkeypatch, (), judge, budget_s=budget_s)
        search.tune_controller = False
        search.sweep = SimpleNamespace(
            full_s=sweep_s, judge=SimpleNamespace(n=4), rounds=[], run=lambda p, deadline: p
        )
        search.pilot = 512
        made = []

        def pilot(p, rival=None, judge=judge, search=search):
            time.sleep(pace * judge.n)
            judge.evaluations += judge.n
            search._first_pace = 2.0  # what `focus_on` finds from the end times
            return p, np.ones(judge.n), {}

        def heading_round(p, c, r, t, judge=judge, made=made):
            time.sleep(round_s)
            judge.evaluations += runs
            made.append(runs)
            return p, c, r, False

        monkeypatch.setattr(search, "focus_on", pilot)
        monkeypatch.setattr(search, "training_part", lambda res: (np.ones(_FakeJudge.n), res))
        monkeypatch.setattr(search, "_heading_round", heading_round)
        monkeypatch.setattr(search, "_split", lambda p, c, r: None)
        t0 = time.monotonic()
        search.run(plan)
        assert len(made) == rounds, budget_s
        assert time.monotonic() - t0 < budget_s


def test_the_controller_tries_run_side_by_side_and_keep_every_setting_that_helps(monkeypatch):
    """Several tries share a batch; of two that each help, the better is kept and the
    other is tried again on top of it, so both end up set, as one after the other would;
    a setting the controller has already is not run."""
    from model.controller import ControllerParams

    same = {"rudder_gain": ControllerParams().rudder_gain}
    tries = (
        same,
        {"rudder_gain": 2.0},
        {"rudder_gain": 4.0},
        {"sheet_min": 0.5},
        {"sweep_stop": 0.5},
    )

    def cost_of(c):  # rudder gain 4 and a 0.5 rad sheet minimum both help; nothing else
        return 5.0 - 2.0 * (c.get("rudder_gain") == 4.0) - 1.0 * (c.get("sheet_min") == 0.5)

    judge = _FakeJudge(cost_of)
    plan, search = _one_site_search(monkeypatch, tries, judge)
    best, cost, _ = search._controller_round(plan)
    assert best.controller == {"rudder_gain": 4.0, "sheet_min": 0.5}
    assert list(cost) == [2.0] * _FakeJudge.n
    # the start and three tries in the first batch; the sheet's again, the sweep's and
    # the gain of 2 (its second chance, on top of the gain of 4); the sweep's again, on
    # top of both
    assert judge.batches == 3 and judge.evaluations == 8 * _FakeJudge.n
    assert same not in judge.seen


def test_the_search_returns_the_best_plan_it_saw_not_a_worse_split(monkeypatch):
    """A split is followed by heading rounds that may win its cost back; when they do
    not, the design must be the best plan evaluated (it used to be the last one: on the
    lake, three splits took the training cost from 0.506 to 0.557 and stayed there)."""
    import numpy as np

    from verify.design import search as S

    judge = _FakeJudge(lambda c: 2.0 if c.get("split") else 1.0)  # the split costs more
    plan, search = _one_site_search(monkeypatch, (), judge)
    search.tune_controller = False

    def split(p, cost, res):
        if len(p.points) > 1:
            return None
        t = S.plan_copy(p)
        t.points = np.vstack([p.points, [[1.0, 1.0]]])
        t.options = [*p.options, [[0.0, 90.0]]]
        t.choice, t.fixed = np.append(p.choice, 0), np.append(p.fixed, False)
        t.why = [*p.why, "split"]
        t.controller = {"split": 1.0}
        return t

    monkeypatch.setattr(search, "_split", split)
    monkeypatch.setattr(search, "_heading_round", lambda p, c, r, t: (p, c, r, False))
    out = search.run(plan)
    assert judge.batches == 2  # the plan, then the split: both evaluated
    assert len(out.points) == 1 and out.controller == {}


def test_a_setting_that_only_speeds_arrivals_a_little_is_not_kept(monkeypatch):
    """A try whose training cost is lower by the time term alone (0.001 a scenario: no
    outcome changes) is noise against what the training scenarios cannot show; one that
    turns a failure into an arrival (1.0 in all) is kept."""
    tries = ({"rudder_gain": 2.0}, {"sheet_min": 0.5})
    n = _FakeJudge.n

    def cost_of(c):
        return 1.0 - 0.001 * (c.get("rudder_gain") == 2.0) - (1.0 / n) * (c.get("sheet_min") == 0.5)

    plan, search = _one_site_search(monkeypatch, tries, _FakeJudge(cost_of))
    best, _, _ = search._controller_round(plan)
    assert best.controller == {"sheet_min": 0.5}


def test_the_focused_training_sample_holds_the_failures_and_stands_for_the_whole_pilot():
    """The heading rounds train on a stratified sample of a pilot run: every failure while
    they fit (two thirds of the sample), arrivals for the rest, each row weighted by its
    stratum's size over the rows drawn from it. Checked against the pilot itself: the
    weighted sum of any per-scenario cost, averaged over many draws, is the pilot's sum
    (unbiased whatever plan is judged, not only the one the strata came from), and the
    weights add up to the pilot's size."""
    import numpy as np

    from verify.design.evaluate import focused_rows

    rng = np.random.default_rng(0)
    failed = rng.random(512) < 0.13
    cost = np.where(failed, 1.0, 0.0) + 0.3 * rng.random(512)  # some plan's costs
    other = rng.random(512) ** 4 * 20  # another plan's, unrelated to the strata
    rows, w = focused_rows(failed, 128, np.random.default_rng(1))
    assert len(rows) == 128 and len(set(rows)) == 128
    assert set(np.nonzero(failed)[0]) <= set(rows)  # 67 failures: all fit
    assert np.isclose(w.sum(), 512)
    for c in (cost, other):
        draws = []
        for k in range(400):
            r, w = focused_rows(failed, 128, np.random.default_rng(k))
            draws.append(np.sum(c[r] * w))
        err = np.std(draws) / np.sqrt(len(draws))
        assert abs(np.mean(draws) - c.sum()) < 4 * err
    many = rng.random(512) < 0.5  # more failures than fit: two thirds of the sample
    r, w = focused_rows(many, 128, np.random.default_rng(2))
    assert many[r].sum() == 85 and np.isclose(w[many[r]].sum(), many.sum())
    assert np.isclose(w.sum(), 512)


class _RowJudge(_FakeJudge):
    """A judge whose lanes cost ``cost_of(the lane's first heading (rad), its row)``, with
    the results a heading round reads (every boat visits the one site)."""

    n = 8

    def run(self, tables, scenarios, controller):
        import time

        import numpy as np

        self.starts.append(time.monotonic())
        self.evaluations += len(scenarios)
        cost = np.array(
            [self.cost_of(t[0][0, 0], r) for t, r in zip(tables, scenarios, strict=True)]
        )
        return {
            "cost": cost,
            "outcome": np.where(cost >= 1.0, "timeout", "reached"),
            "time_in_site": np.ones((len(scenarios), 1)),
            "end_x_m": np.zeros(len(scenarios)),
            "end_y_m": np.zeros(len(scenarios)),
        }


def test_a_heading_change_that_helps_only_the_boats_it_was_chosen_on_is_not_kept(monkeypatch):
    """Of the many changes a heading round tries, the best on the training boats is partly
    luck: on Brest 35 minutes of rounds took the training cost from 0.554 to 0.300 and the
    validation from 86.8 to 87.0 % arrival. A change is kept only when it also lowers the
    cost of held-out boats. Here the second list makes the 4 training boats arrive and
    the 4 held-out ones fail worse: not kept; with held-out boats that it helps too, kept;
    and without held-out boats (the rule off) all 8 train, and the change, which lowers
    their cost in all, is kept, as before."""
    import numpy as np

    from model.angles import bearing_to_math

    second = bearing_to_math(180.0)

    def search_with(held_out_helped):
        def cost_of(first, row):
            if not np.isclose(first, second):
                return 1.0  # the first list: every boat fails
            return 0.0 if row < 4 or held_out_helped else 1.5

        judge = _RowJudge(cost_of)
        plan, search = _one_site_search(monkeypatch, (), judge)
        plan.options = [[[0.0, 90.0], [180.0, 270.0]]]
        return plan, search

    for held_out, helped, kept in ((True, False, False), (True, True, True), (False, False, True)):
        plan, search = search_with(helped)
        search._n_train = 4 if held_out else None
        cost, res = search.evaluate(plan)
        assert len(cost) == (4 if held_out else 8)
        out, *_ = search._heading_round(plan, cost, res, {})
        assert (out.choice[0] == 1) == kept, (held_out, helped)


def test_the_kept_lists_that_can_reach_land_are_the_ones_made_safe(tmp_path):
    """On the tiny bay designed mission with D22's list turned into the rock south of it
    ([180, 160, 200], the repair test's defect), `Sailor.safer` (the first step of repair
    for failing sites and of design for kept ones) changes only lists with a heading that
    can reach land from more than a tenth of the cell, D22 among them, and in each only
    such headings, each replaced by a safe one."""
    import numpy as np

    from verify.design import layout as L
    from verify.design.search import Sailor
    from verify.missions.mission import compile_mission

    text = (FIXTURE / "mission.toml").read_text()
    (tmp_path / "mission.toml").write_text(text.replace(GOOD, DEFECT))
    (tmp_path / "island.geojson").write_text((FIXTURE / "island.geojson").read_text())
    m = load_mission(tmp_path / "mission.toml")
    sailor = Sailor(compile_mission(m))
    points = np.array([s.point for s in m.sites], float)
    lists = [list(s.headings_deg) for s in m.sites]
    names = [s.name for s in m.sites]
    safer = sailor.safer(points, lists, range(len(points)))
    assert "D22" in [names[k] for k in safer]
    for k, new in safer.items():
        hs = next(sailor._scores(points, [k]))
        safe = dict(zip(hs.headings_deg, hs.safe, strict=True))
        for old, h in zip(lists[k], new, strict=True):
            assert h == old or (safe[old] < L.SAFE_LISTED and safe[h] >= L.SAFE_LISTED)
        assert new != lists[k]


def test_a_heading_change_that_loses_runs_of_the_deterministic_sweep_is_not_kept(monkeypatch):
    """A change the noisy rounds keep must not bring fewer of the sweep's runs home: on
    Brest a repair's noisy rounds changed D39's list for a campaign gain and its audit
    fell from 853 to 838 of 864. Here the second list helps every noisy boat; with a
    sweep that says it loses runs it is not kept, with one that says it loses none it
    is."""
    import numpy as np

    from model.angles import bearing_to_math

    second = bearing_to_math(180.0)

    class Sweep:
        judge = _RowJudge(lambda first, row: 0.0)

        def __init__(self, ok):
            self.ok, self.asked = ok, []

        def has_base(self, plan):
            return True

        def keeps(self, plan, trial):
            self.asked.append(int(trial.choice[0]))
            return self.ok, "sweep 10 -> 9 of 12 reach, 0 -> 0 lost"

    for ok in (False, True):
        judge = _RowJudge(lambda first, row: 0.0 if np.isclose(first, second) else 1.0)
        plan, search = _one_site_search(monkeypatch, (), judge)
        plan.options = [[[0.0, 90.0], [180.0, 270.0]]]
        search.sweep = Sweep(ok)
        cost, res = search.evaluate(plan)
        out, *_ = search._heading_round(plan, cost, res, {})
        assert search.sweep.asked == [1]
        assert (out.choice[0] == 1) == ok
