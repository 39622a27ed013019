"""The on-board controller (paper, section 3.1.2), GPS and compass only, as a pure function.

One call is one control tick. Its inputs are the sensor `Readings`, the mission's lookup
table and the controller parameters; there is no wind anywhere in its signature. Per tick:

1. Site: the reference point nearest the GPS fix (this is the Voronoi cell; no polygon
   test). Ties go to the lower index. Before the first fix there is no site (-1): the
   rudder stays at 0 and the sheet at the power-up trim. (With the lookup's optional
   grid of candidates only the few sites that can be nearest in the fix's square are
   compared: the same site, found faster; see `nearest_in_grid`.)
2. On a site change: heading index back to 0, the sail search restarts, the course check
   restarts (grace period, new checkpoint).
3. Course check (remark 3.5). ``check_t`` counts GPS time since the last heading change,
   starting at ``-check_grace``: when it reaches 0 the checkpoint is the current fix; every
   ``check_window`` after that the course over ground from the checkpoint to the current
   fix must be within ``check_tol`` of the target heading (a boat that has not moved at
   all fails). If not, the next heading of the
   site is taken (after the last, the first again). Either way the checkpoint moves to the
   current fix.
4. Sail (section 3.2), without knowing the wind. After any heading change the search is in
   phase WAIT: it holds the trim it had (``best_sheet``; half-way between ``sheet_min`` and
   ``sheet_max`` at power-up) while the rudder turns the boat, until the compass is within
   ``sail_on_course`` of the target at a GPS fix. (Without this wait the sweep would measure
   the turn, not the sheet: a departure from the paper's text, which leaves it open.) Then a
   sequence of trials: a trial holds one sheet value for ``sail_settle`` seconds (the boat's
   speed settles; the hull's time constant is p9/p2 = 10 s), then measures the GPS velocity
   along the target heading over the next ``sail_dwell`` seconds: the least-squares slope of
   the progress along the target against time, over every fix of the dwell (a few metres of
   GPS noise would swamp a two-point difference at these speeds). Phase SWEEP tries
   ``sweep_n`` evenly spaced sheet values from ``sheet_min`` to ``sheet_max`` and keeps the
   best (from tight to loose; with ``sweep_stop`` > 0, it ends early at a trial slower
   than ``sweep_stop`` times the best so far: looser sheets only slow the boat further,
   and near the wind they stop it). Then hill climbing: phase TRY holds best +-
   ``climb_delta``; a faster trial becomes
   the new best (same direction again), a slower one flips the direction and goes to phase
   REF, which re-measures the best sheet so that the comparison never uses a stale speed
   (the wind changes), and back to TRY.
5. Rudder: proportional on the wrapped heading error ``e = target - compass``,
   ``u1 = -clip(rudder_gain * e, -rudder_max, rudder_max)`` (a positive rudder turns the
   boat clockwise in the paper's model); beyond +-90 degrees of error, full lock toward the
   target.

Getting out of trouble (settings with defaults; ``PAPER`` turns them all off, so that the
paper's literal controller stays available as ``[controller] preset = "paper"``):

* Site hysteresis (``site_margin``, 15 m): a new site is taken only when its reference
  point is that much nearer than the current one, so GPS noise along a cell edge does not
  flip the site (and restart the sail search) at every fix. A site of the table may have
  its own margin (``Lookup.margins``): a beat tacks where it crosses a cell's edge, and a
  wide margin in open water keeps its tacks far apart.
* Stall check (``stall_speed``, 0.15 m/s, every ``stall_window``, 30 s): during the grace
  period, a boat on its heading (compass within ``sail_on_course``) that moved less than
  stall_speed * stall_window over a window has stalled on it (inside the no-go zone):
  the next heading is taken at once, not after the whole grace period and window. A
  boat still turning onto its heading is slow too, and is left alone.
* Unpinning (``unpin_after``, 30 s): a boat whose compass stays off course (beyond
  ``sail_on_course``) that long, in any phase of the search, is held there by its own
  sail (the sail's torque against a rudder at full lock, e.g. dead downwind with the
  sheet tight); the sheet then steps through the sweep's values, one per trial period,
  until one lets the rudder turn the boat. (The timer holds during compass outages, and
  a heading change does not reset it: a boat that cannot turn cannot turn onto the new
  heading either.)
* Keeping the trim (``sail_keep``, 20 deg): after a heading change to a target this close
  to the old one, the search re-measures its trim (REF) instead of waiting and sweeping.
* Turning away from irons (``irons_memory``, off by default; 600 s is a good value where
  there is room: `sailverify design` tries it): a boat with no way on (it moved
  less than the stall check's distance over a stall window, whatever it was doing, and
  its compass turned less than ``irons_clear`` over it) lies with its bow near the wind,
  because only there is the sail slack; its compass heading then is the controller's
  estimate of where the wind comes from. (A boat that turned more was spinning on the
  spot, bearing away from irons or round after it, with its bow anywhere: taking its
  compass then sent the next turns "away" from a wind 100 degrees off the real one.)
  For ``irons_memory`` seconds after that, a turn of more than ``sail_on_course`` whose
  short way would cross the estimate goes the long way round (a gybe, not a tack): the
  short way led the boat into irons, and with no water speed the rudder cannot carry it
  through the wind. A later stall refreshes the estimate. After a stall the sheet is held at
  ``irons_sheet`` (0 deg: hauled flat), which bears the bow away (see `sheet_command`),
  until the bow is ``irons_clear`` (45 deg) off the estimate or for one stall window.
  Hauled flat, the sail draws however near the wind the bow lies: a boat that its rudder
  steered to within a few degrees of head to wind before it lost way (in calm water, with
  a heading equal to the wind's direction, exactly there) is turned off the wind; with a
  5 deg sheet the sail stayed slack within 5 deg of the wind and such a boat stayed for
  good. Past 45 deg off the wind the flat sail spins the boat on towards dead downwind (it
  only turns, it does not drive), so the search's trim takes over there.
  And at a heading change (a new site, or a failed check) a heading less than
  ``irons_skip`` (30 deg) from the estimate is skipped: the next one in the list's order
  is taken, unless every heading of the site is that near. ``irons_memory`` 0 turns all
  three off. With ``irons_tack`` 1 (0 by default) the long way round is taken only after
  a failed tack: a stall while the compass was still off the target (the boat turned
  toward it and lost its way in the wind), for ``irons_memory`` seconds; until then a
  turn across the estimate goes the short way, a tack, which loses less ground where the
  boat has the speed to carry through the wind. With 2 it is never taken: the estimate
  only skips headings and bears the boat away (a gybe costs the most in a narrow beat).
* Bracketing the wind (``irons_spread``, off by default): a stalled bow says only that
  the wind lies within ``irons_spread`` of it. While the estimate is known, a new stall's
  arc is intersected with the estimate's and the estimate is the middle of the overlap
  (`wind_estimate`; no overlap, the wind having shifted: the new bow alone). Two stalls
  either side of the wind then bracket it, where taking each bow for the wind skipped
  the one heading between them that was sailable and sent the boat back and forth
  between the two that stalled.
* Keeping a working heading (``keep_heading``, off by default): at a site change, a boat
  on course on its heading (compass within ``sail_on_course``) takes the new site's
  listed heading nearest it, if one is within ``keep_heading``, instead of the list's
  first: a beat holds its tack across cells rather than trying each cell's first heading
  (often the one into the wind) again. A mission must be designed for it: the later
  headings of a list need not be safe from the whole cell.
* Slow headings (``check_slow``, off by default): the course check also misses when the
  progress along the heading over its window is below ``check_slow`` times the boat's
  best recent speed (the fastest sail trial on any heading, fading exponentially with
  the time constant ``fast_memory``, 600 s). A heading 30 deg off the wind passes the
  course check (the boat crawls along it at a fifth of its close-hauled speed) and
  would be held for good; with 0.4 it is given up for the next one.
* Resuming (``resume``, off by default; 1: on): a boat that re-enters the site it has
  just left takes the heading it held there, not the list's first. A beat zigzags
  between two cells, and each return would otherwise try the first heading again (often
  the one that stalled or crawled) before the one that worked.
* Dead reckoning (``dead_reckon``, off by default; 1: on): after a first fix, a tick
  without one carries the position on from the last along the compass, at the speed the
  sail search last measured on the heading (else the best recent one); the site lookup
  and the shore guards use it, so a boat blind for minutes still changes site. The
  course check, the stall check and the sail search wait for fixes.
* Shore guards (``Lookup.guard``, from the mission's ``guard_deg``/``guard_m``): a
  heading is given up where the position lies past its guard's half-plane, for the next
  one within its guard and away from the wind's estimate, and skipped there at a heading
  change (`within_guard`, `skip_upwind`).
* Integral rudder (``rudder_ki``, default 0 = the paper's proportional rudder): the
  integral of the error since the heading change (conditional integration: it grows
  only while the command stays inside the rudder's limits, and not past 90 degrees of
  error) removes the steady heading error that the sail's torque leaves.
* At a limit of the sheet, hill climbing turns round instead of trying the same sheet.

Exactly head to wind the sail is slack for every sheet (the paper's model): no force, no
torque, and with no water speed the rudder does nothing either, so nothing the
controller does can turn the boat; it drifts backward until a wave or a wind shift
turns it. The stall check makes it take its next heading quickly, so that it is steering
for a sailable heading the moment the boat falls off.

Sensor faults (what we chose):

* No GPS fix: the site, the course check and the sail search hold. Their timers
  (``check_t``, ``trial_t``) pause, so a window or a trial always spans the stated amount of
  time *with* GPS. The speed of a trial is fitted against real time (``mark_age`` always
  runs), so an outage inside a trial does not bias it. The commands keep being issued
  (the sheet stays where the search has it).
* No compass: the rudder holds its last command; everything else goes on.

All timers are in seconds, all angles in radians (math convention), positions in metres.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from model import trig
from model.angles import deg_to_rad, wrap_pi

WAIT, SWEEP, TRY, REF = 0, 1, 2, 3  # sail search phases
NO_SITE = -1


class Lookup(NamedTuple):
    """The mission's table, compiled offline: reference points and ordered headings.

    The headings' unit vectors are part of the table (computed once, offline, by
    `make_lookup`): the controller projects on them instead of calling cos and sin, which
    is cheaper on a microcontroller and makes the exported C controller compute with the
    very same numbers.
    """

    points: jnp.ndarray  # [S, 2] reference points (m, local ENU)
    headings: jnp.ndarray  # [S, H] headings (rad, math convention), padded past counts
    counts: jnp.ndarray  # [S] int32: number of headings of each site (>= 2)
    east: jnp.ndarray  # [S, H] cos(heading)
    north: jnp.ndarray  # [S, H] sin(heading)
    # Optional (None: compare every site): per square of a grid, the sites that can be
    # nearest there (`verify.missions.site_grid`), so that the site lookup compares a few.
    near: jnp.ndarray | None = None  # [ny, nx, K] int32, ascending, padded by repeats
    near_grid: jnp.ndarray | None = None  # [3]: x0, y0 (m) of square (0, 0), 1 / side (1/m)
    # Optional (None: the controller's site_margin everywhere): each site's own hysteresis
    # (m), how much nearer another reference point must be before a boat leaves it; NaN:
    # the controller's site_margin there. A designed mission gives open water a wide one
    # (a beat's tacks far apart) and the shore a narrow one (no heading held onto land).
    margins: jnp.ndarray | None = None  # [S]
    # Optional (None: no guard): each heading's shore guard, computed offline where a
    # heading reaches land from a corner of the cell (`verify.design.guard`): the heading is
    # given up where the fix lies more than c metres from the reference point in the
    # direction (east, north) of the shore it would reach, instead of the whole cell
    # giving it up. [..., 0:2] the unit vector, [..., 2] c (m; inf: no guard).
    guard: jnp.ndarray | None = None  # [S, H, 3]


def make_lookup(
    points, headings, counts, dtype=jnp.float32, grid=None, margins=None, guard=None
) -> Lookup:
    """The table from reference points (m), headings (rad) and counts; padding becomes 0.
    Leading axes are kept: [n, S, H] headings and [n, S] counts give n tables. ``grid``:
    a `verify.missions.site_grid.SiteGrid` of the same points, or None. ``margins``: [S]
    (or [n, S]) per-site hysteresis (m, NaN: the controller's), or None. ``guard``: a pair
    of [S, H] (or [n, S, H]) arrays, each heading's shore guard: the direction (rad, math
    convention) and the distance from the reference point (m, inf: none) past which the
    heading is given up; or None."""
    h = np.asarray(headings, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    if grid is not None and (pts.shape[-2:] != grid.points.shape or (pts != grid.points).any()):
        raise ValueError("the site grid was made for other reference points")
    valid = np.arange(h.shape[-1]) < np.asarray(counts)[..., None]
    h = np.where(valid, np.nan_to_num(h), 0.0)
    as_f = lambda a: jnp.asarray(np.asarray(a, np.float64), dtype)  # noqa: E731
    return Lookup(
        points=as_f(pts),
        headings=as_f(h),
        counts=jnp.asarray(counts, jnp.int32),
        east=as_f(np.where(valid, np.cos(h), 0.0)),
        north=as_f(np.where(valid, np.sin(h), 0.0)),
        near=None if grid is None else jnp.asarray(grid.candidates, jnp.int32),
        near_grid=None if grid is None else as_f([grid.x0, grid.y0, 1.0 / grid.size]),
        margins=None if margins is None else as_f(margins),
        guard=None if guard is None else as_f(_guard_table(*guard, valid)),
    )


def _guard_table(direction, distance, valid) -> np.ndarray:
    """[..., S, H, 3] east, north, distance (m; inf where none or past the counts)."""
    a = np.nan_to_num(np.asarray(direction, np.float64))
    c = np.where(valid, np.asarray(distance, np.float64), np.inf)
    return np.stack([np.cos(a), np.sin(a), c], axis=-1)


class ControllerParams(NamedTuple):
    """Every number of the on-board controller, with its default and unit."""

    rudder_gain: float = 3.0  # proportional gain (rad of rudder per rad of heading error)
    rudder_max: float = math.pi / 4  # rudder saturation (rad); past 45 deg the rudder loses torque
    sheet_min: float = deg_to_rad(15.0)  # smallest mainsheet tried (rad); 0 would spin the boat
    sheet_max: float = math.pi / 3  # largest mainsheet length tried (rad); see below
    sweep_n: int = 7  # sheet values of the global sweep (>= 2), evenly spaced
    sweep_stop: float = 0.0  # the sweep ends at a trial this much slower than the best (-)
    climb_delta: float = 0.05  # hill-climbing step (rad)
    sail_on_course: float = deg_to_rad(20.0)  # heading error below which the sweep starts (rad)
    sail_settle: float = 5.0  # time a new sheet value settles before measuring (s, >= 0)
    sail_dwell: float = 10.0  # time the speed is measured over (s, > 0)
    check_grace: float = 120.0  # GPS time after a heading change before the check starts (s)
    check_window: float = 30.0  # observation window of the course check (s, > 0)
    check_tol: float = deg_to_rad(40.0)  # half-width of the tolerance zone (rad)
    # Getting out of trouble (see "Getting out of trouble" above; PAPER turns them off).
    site_margin: float = 15.0  # a new site must be this much nearer than the current (m)
    unpin_after: float = 30.0  # WAIT this long off course: step the sheet to help (s)
    stall_window: float = 30.0  # stall check period during the grace period (s, > 0)
    stall_speed: float = 0.15  # slower than this over a window is a stall (m/s); 0: off
    sail_keep: float = deg_to_rad(20.0)  # a new target this close keeps the trim (rad)
    rudder_ki: float = 0.0  # integral gain (rad of rudder per rad s of error); 0: off
    irons_memory: float = 0.0  # after a stall, turn away from it this long (s); 0: off
    irons_sheet: float = 0.0  # sheet held for a stall window after one (rad): hauled flat
    irons_clear: float = deg_to_rad(45.0)  # ... or until the bow is this far off the wind (rad)
    irons_skip: float = deg_to_rad(30.0)  # after a stall, skip headings this near it (rad)
    irons_spread: float = 0.0  # a stalled bow lies at most this far off the wind (rad); 0: off
    check_slow: float = 0.0  # a check also misses below this x the recent best speed (-); 0: off
    fast_memory: float = 600.0  # time constant of that best speed's fading (s, > 0)
    resume: float = 0.0  # 1: back in the site just left, take the heading held there; 0: off
    keep_heading: float = 0.0  # a new site listing a working heading this near keeps it (rad)
    # turns across the wind's estimate: 0 the long way round (a gybe), 1 a tack first and a
    # gybe only after a failed one, 2 always the short way (a tack)
    irons_tack: float = 0.0
    dead_reckon: float = 0.0  # 1: without a fix, carry the position on by compass and speed; 0: off


# The paper's literal controller (`[controller] preset = "paper"`): no hysteresis, no
# unpinning, no stall check, a sweep after every heading change, a proportional rudder.
PAPER = dict(
    site_margin=0.0,
    unpin_after=math.inf,
    stall_speed=0.0,
    sail_keep=0.0,
    sweep_stop=0.0,
    rudder_ki=0.0,
    irons_memory=0.0,
    check_slow=0.0,
    resume=0.0,
    keep_heading=0.0,
    irons_tack=0.0,
    dead_reckon=0.0,
)


class ControllerState(NamedTuple):
    """Everything the controller remembers between ticks."""

    site: jnp.ndarray  # int32, current site (NO_SITE before the first fix)
    heading_idx: jnp.ndarray  # int32, index into the site's heading list
    phase: jnp.ndarray  # int32, WAIT | SWEEP | TRY | REF
    sweep_idx: jnp.ndarray  # int32, sheet value being tried in SWEEP
    climb_dir: jnp.ndarray  # +1.0 or -1.0, direction of the next TRY
    best_sheet: jnp.ndarray  # best sheet found so far (rad)
    best_speed: jnp.ndarray  # its measured speed along the target (m/s); -inf = none yet
    trial_t: jnp.ndarray  # GPS time into the current trial (s)
    mark_x: jnp.ndarray  # fix at the start of the speed measurement (m)
    mark_y: jnp.ndarray
    mark_age: jnp.ndarray  # real time since that fix (s)
    fit_n: jnp.ndarray  # least-squares sums over the fixes since the mark: count,
    fit_t: jnp.ndarray  # sum of times (s),
    fit_tt: jnp.ndarray  # sum of squared times (s^2),
    fit_p: jnp.ndarray  # sum of progress along the target (m),
    fit_tp: jnp.ndarray  # sum of time * progress (m s)
    check_t: jnp.ndarray  # GPS time of the course check (s); < 0 during the grace period
    check_x: jnp.ndarray  # course checkpoint (m)
    check_y: jnp.ndarray
    rudder: jnp.ndarray  # last rudder command (rad), held without compass
    off_course_t: jnp.ndarray  # time with the compass off course since last on it (s)
    stall_t: jnp.ndarray  # GPS time of the stall check (s)
    stall_x: jnp.ndarray  # fix at the start of the stall window (m)
    stall_y: jnp.ndarray
    stall_heading: jnp.ndarray  # compass at the start of the stall window (rad)
    rudder_i: jnp.ndarray  # integral of the heading error since the heading change (rad s)
    upwind: jnp.ndarray  # compass at the last stall: where the wind comes from, roughly (rad)
    upwind_age: jnp.ndarray  # time since that stall (s); inf: none yet
    upwind_half: jnp.ndarray  # how far off the wind the estimate may be (rad; irons_spread)
    tack_age: jnp.ndarray  # time since a stall while turning to the target (a failed tack; s)
    bearing_away: jnp.ndarray  # bool: the sheet is at irons_sheet to bear away from it
    fast: jnp.ndarray  # the best trial speed of recent trials, any heading (m/s), fading
    left_site: jnp.ndarray  # int32, the site left at the last site change (NO_SITE: none)
    left_idx: jnp.ndarray  # int32, the heading index held there when it was left
    dr_x: jnp.ndarray  # the position: the last fix, carried on by dead reckoning (m)
    dr_y: jnp.ndarray


class Commands(NamedTuple):
    rudder: jnp.ndarray  # u1 (rad)
    sheet: jnp.ndarray  # u2 (rad)


class ControllerOutput(NamedTuple):
    """Commands plus what the engine records (events are this tick's, as bools)."""

    commands: Commands
    site: jnp.ndarray  # int32, site after this tick (NO_SITE before the first fix)
    heading_idx: jnp.ndarray  # int32, index of the target in the site's list
    phase: jnp.ndarray  # int32, sail search phase after this tick
    target: jnp.ndarray  # target heading (rad, math convention); 0 before the first fix
    site_changed: jnp.ndarray  # bool
    heading_switched: jnp.ndarray  # bool: the course check failed and the next heading was taken
    sweep_started: jnp.ndarray  # bool: the sail search restarted


def controller_init(like, cp: ControllerParams) -> ControllerState:
    """State before the first tick. ``like`` (a float array) gives shape and dtype."""
    zero = jnp.zeros_like(like)
    izero = jnp.zeros(jnp.shape(like), dtype=jnp.int32)
    return ControllerState(
        site=izero + NO_SITE,
        heading_idx=izero,
        phase=izero + WAIT,
        sweep_idx=izero,
        climb_dir=zero + 1.0,
        best_sheet=zero + 0.5 * (cp.sheet_min + cp.sheet_max),
        best_speed=zero - jnp.inf,
        trial_t=zero,
        mark_x=zero,
        mark_y=zero,
        mark_age=zero,
        fit_n=zero + 1.0,
        fit_t=zero,
        fit_tt=zero,
        fit_p=zero,
        fit_tp=zero,
        check_t=zero - cp.check_grace,
        check_x=zero,
        check_y=zero,
        rudder=zero,
        off_course_t=zero,
        stall_t=zero,
        stall_x=zero,
        stall_y=zero,
        stall_heading=zero,
        rudder_i=zero,
        upwind=zero,
        upwind_age=zero + jnp.inf,
        upwind_half=zero,
        tack_age=zero + jnp.inf,
        bearing_away=izero > 0,
        fast=zero,
        left_site=izero + NO_SITE,
        left_idx=izero,
        dr_x=zero,
        dr_y=zero,
    )


def nearest_site(x, y, points):
    """Index of the reference point nearest (x, y): the Voronoi cell it lies in."""
    d2 = (points[:, 0] - x) ** 2 + (points[:, 1] - y) ** 2
    return jnp.argmin(d2).astype(jnp.int32)


def nearest_in_grid(x, y, points, near, near_grid):
    """`nearest_site`, comparing only the candidates of the square of (x, y) (off the grid:
    of the square at its edge). The same index: the nearest site is among them, in
    ascending order, and the distances are computed the same way."""
    ny, nx = near.shape[0], near.shape[1]
    i = jnp.clip(jnp.floor((x - near_grid[0]) * near_grid[2]), 0, nx - 1).astype(jnp.int32)
    j = jnp.clip(jnp.floor((y - near_grid[1]) * near_grid[2]), 0, ny - 1).astype(jnp.int32)
    cand = near[j, i]
    return cand[nearest_site(x, y, points[cand])]


def site_with_margin(x, y, lookup: Lookup, current, margin):
    """The site after a fix at (x, y): the nearest reference point, but the current site
    is kept unless the nearest is more than ``margin`` metres nearer (no chatter along a
    cell edge from GPS noise). Before the first site (``current`` < 0): the nearest."""
    points = lookup.points
    if lookup.near is None:
        best = nearest_site(x, y, points)
    else:
        best = nearest_in_grid(x, y, points, lookup.near, lookup.near_grid)
    d2 = lambda i: (points[i, 0] - x) ** 2 + (points[i, 1] - y) ** 2  # noqa: E731  as there
    closer = jnp.sqrt(d2(best)) + margin < jnp.sqrt(d2(jnp.maximum(current, 0)))
    return jnp.where((current < 0) | closer, best, current).astype(jnp.int32)


def leaving_margin(lookup: Lookup, current, cp: ControllerParams):
    """The hysteresis of leaving site ``current`` (m): the site's own margin where the
    table has one, else the controller's ``site_margin``."""
    if lookup.margins is None:
        return cp.site_margin
    own = lookup.margins[jnp.maximum(current, 0)]
    return jnp.where(jnp.isnan(own), cp.site_margin, own)


def sheet_command(cs: ControllerState, cp: ControllerParams):
    """The sheet the search holds in its current phase (rad).

    While bearing away (for at most one stall window after the boat was found with no way
    on, until the bow is ``irons_clear`` off where it was), ``irons_sheet``: the sail draws
    as soon as the bow is more than that off the wind, and with the sheet that tight its torque
    turns the bow away from the wind and gives the boat way (with a loose sheet the sail
    is slack over a wider angle, and where it draws it turns the bow up into the wind).

    In any phase, once the boat has been off course (compass error beyond
    ``sail_on_course``) for ``unpin_after`` seconds, the sheet steps through the sweep's
    values instead, one every trial period, because a trim can pin the boat against its
    rudder (the sail's torque turns the boat as well) and another one lets it turn."""
    # jnp, not the operator: with numpy scalars float32 / int32 would be float64
    step = (cp.sheet_max - cp.sheet_min) / jnp.asarray(cp.sweep_n - 1, jnp.int32)
    sweep = cp.sheet_min + step * cs.sweep_idx
    trial = jnp.clip(cs.best_sheet + cs.climb_dir * cp.climb_delta, cp.sheet_min, cp.sheet_max)
    unpinning = cs.off_course_t >= cp.unpin_after
    late = jnp.where(unpinning, cs.off_course_t - cp.unpin_after, 0.0)
    k = jnp.floor(late / (cp.sail_settle + cp.sail_dwell)).astype(jnp.int32) % cp.sweep_n
    held = cp.sheet_min + step * k
    search = jnp.where(cs.phase == SWEEP, sweep, jnp.where(cs.phase == TRY, trial, cs.best_sheet))
    # no way on a moment ago: a tight sheet, whose sail turns the bow off the wind
    return jnp.where(cs.bearing_away, cp.irons_sheet, jnp.where(unpinning, held, search))


def rudder_law(e, cp: ControllerParams, integral=0.0):
    """Rudder (rad) for a heading error e = wrap(target - compass) (rad) and the error's
    integral (rad s): saturated PI, full lock toward the target past 90 degrees."""
    prop = -jnp.clip(cp.rudder_gain * e + cp.rudder_ki * integral, -cp.rudder_max, cp.rudder_max)
    lock = jnp.where(e >= 0.0, -cp.rudder_max, cp.rudder_max)
    return jnp.where(jnp.abs(e) > 0.5 * jnp.pi, lock, prop)


def wind_estimate(upwind, half, age, compass, cp: ControllerParams):
    """Where the wind comes from (rad) and how far off that may be (rad), after a stall
    with the bow at ``compass`` (rad), given the estimate before it (``upwind``, ``half``,
    made ``age`` s ago). A stalled bow lies within ``irons_spread`` of the wind, so the
    wind lies in both stalls' arcs while the estimate is known: the middle of their
    overlap (two stalls either side of the wind bracket it). Without an overlap (the wind
    shifted), or with ``irons_spread`` 0, the bow alone."""
    c = wrap_pi(upwind - compass)
    lo = jnp.maximum(-cp.irons_spread, c - half)
    hi = jnp.minimum(cp.irons_spread, c + half)
    both = (cp.irons_spread > 0.0) & (age < cp.irons_memory) & (lo <= hi)
    middle = wrap_pi(compass + 0.5 * (lo + hi))
    return jnp.where(both, middle, compass), jnp.where(both, 0.5 * (hi - lo), cp.irons_spread)


def turn_error(e, compass, upwind, known, cp: ControllerParams):
    """The heading error to steer by (rad): ``e`` itself, or, while the estimate of the
    wind's direction ``upwind`` (rad) is ``known`` (younger than ``irons_memory``), the
    long way round (``e`` -+ 2 pi, so the rudder locks the other way) when the short way
    of a turn of more than ``sail_on_course`` would pass through it."""
    d = wrap_pi(upwind - compass)
    crosses = (d * e >= 0.0) & (jnp.abs(d) <= jnp.abs(e)) & (jnp.abs(e) > cp.sail_on_course)
    away = crosses & known
    return jnp.where(away, jnp.where(e >= 0.0, e - 2.0 * jnp.pi, e + 2.0 * jnp.pi), e)


def skip_upwind(headings, count, first, upwind, known, cp: ControllerParams, free=None):
    """The heading to take at a heading change (index into the site's ``headings``, rad):
    the first one from ``first`` on, in the list's (cyclic) order, that is more than
    ``irons_skip`` away from the estimate of the wind's direction ``upwind`` (rad) while
    the estimate is ``known`` (younger than ``irons_memory``); ``first`` when none is,
    or with no estimate. ``free`` ([H] bool, or None: all): the headings the boat may
    hold where it is (`within_guard`); among those away from the wind, one of them is
    taken if there is one (a heading into the wind would leave the boat in irons by the
    shore: the wind's estimate comes first)."""
    order = (first + jnp.arange(headings.shape[-1])) % count
    ok = away_from_wind(headings, count, upwind, known, cp)[order]
    if free is None:
        return jnp.where(ok.any(), order[jnp.argmax(ok)], first)
    both = ok & free[order]
    k = jnp.where(both.any(), jnp.argmax(both), jnp.where(ok.any(), jnp.argmax(ok), 0))
    return order[k]


def away_from_wind(headings, count, upwind, known, cp: ControllerParams):
    """[H] bool: the site's headings (rad) that `skip_upwind` would not skip for the wind."""
    near = jnp.abs(wrap_pi(headings - upwind)) < cp.irons_skip
    return (jnp.arange(headings.shape[-1]) < count) & ~(near & known)


def within_guard(x, y, lookup: Lookup, at):
    """[H] bool: the headings of site ``at`` that a boat at (x, y) (m) may hold, those
    whose shore guard it has not passed (it lies at most the guard's distance from the
    reference point in the guard's direction); None where the table has no guards."""
    if lookup.guard is None:
        return None
    g = lookup.guard[at]
    dx, dy = x - lookup.points[at, 0], y - lookup.points[at, 1]
    return dx * g[:, 0] + dy * g[:, 1] <= g[:, 2]


def integrate_error(integral, e, cp: ControllerParams, dt, active):
    """The error's integral after this tick (rad s), with anti-windup: it grows only while
    ``active`` (compass and site), within +-90 degrees, and while the PI command it gives
    stays inside the rudder's limits (conditional integration)."""
    grown = integral + e * dt
    inside = jnp.abs(cp.rudder_gain * e + cp.rudder_ki * grown) <= cp.rudder_max
    return jnp.where(active & (jnp.abs(e) <= 0.5 * jnp.pi) & inside, grown, integral)


FIT = ("fit_n", "fit_t", "fit_tt", "fit_p", "fit_tp")
FIT_START = (1.0, 0.0, 0.0, 0.0, 0.0)  # the mark itself: one fix at t = 0, p = 0


def _fitted_speed(n, st, stt, sp, stp, p, age, dt):
    """Least-squares slope of progress against time over the fixes since the mark (m/s).

    With fewer than two distinct times (a dwell shorter than a tick) it falls back to the
    two-point speed.
    """
    den = n * stt - st * st
    two_point = p / jnp.maximum(age, dt)
    return jnp.where(den > 0.0, (n * stp - st * sp) / jnp.where(den > 0.0, den, 1.0), two_point)


def _sail_search(
    cs: ControllerState, fix, gx, gy, east, north, compass_ok, on_course, restart, keep, cp, dt
):
    """Advance the sail search by one tick. Returns the updated search fields as a dict.

    ``keep``: at a restart, the new target is close to the old one, so the trim is kept
    and re-measured (REF) instead of waiting and sweeping again."""
    waiting = cs.phase == WAIT
    start = waiting & fix & on_course  # on course at last: the sweep begins at this fix
    trial_t = jnp.where(fix & ~waiting, cs.trial_t + dt, cs.trial_t)
    mark_age = cs.mark_age + dt
    # this fix's progress along the target since the mark, and its time (s)
    p = (gx - cs.mark_x) * east + (gy - cs.mark_y) * north
    take = fix & ~waiting
    fit = [
        cs.fit_n + jnp.where(take, 1.0, 0.0),
        cs.fit_t + jnp.where(take, mark_age, 0.0),
        cs.fit_tt + jnp.where(take, mark_age * mark_age, 0.0),
        cs.fit_p + jnp.where(take, p, 0.0),
        cs.fit_tp + jnp.where(take, mark_age * p, 0.0),
    ]
    settled = fix & ~waiting & (cs.trial_t < cp.sail_settle) & (trial_t >= cp.sail_settle)
    mark_x = jnp.where(settled, gx, cs.mark_x)
    mark_y = jnp.where(settled, gy, cs.mark_y)
    mark_age = jnp.where(settled, 0.0, mark_age)
    fit = [jnp.where(settled, f0, f) for f, f0 in zip(fit, FIT_START, strict=True)]

    done = fix & ~waiting & (trial_t >= cp.sail_settle + cp.sail_dwell)
    speed = _fitted_speed(*fit, p, mark_age, dt)
    held = sheet_command(cs, cp)
    better = speed > cs.best_speed
    in_sweep, in_try = cs.phase == SWEEP, cs.phase == TRY
    sweep_idx = cs.sweep_idx + jnp.where(in_sweep, 1, 0)
    keep_best = (in_sweep | in_try) & better  # the trial beats the best: it becomes the best
    # the sheets go from tight to loose: one much slower than the best is past it, and
    # looser ones would only slow the boat further (a close-hauled boat to a stop)
    past = (cp.sweep_stop > 0.0) & (cs.best_speed > 0.0) & (speed < cp.sweep_stop * cs.best_speed)
    phase_next = jnp.where(
        in_sweep,
        jnp.where((sweep_idx >= cp.sweep_n) | past, TRY, SWEEP),
        jnp.where(in_try & ~better, REF, TRY),
    )
    climb_dir = jnp.where(in_try & ~better, -cs.climb_dir, cs.climb_dir)
    best_sheet = jnp.where(done & keep_best, held, cs.best_sheet)
    # At a limit of the sheet, a climb outward would try the very same sheet again:
    # climb the other way.
    to_try = done & (phase_next == TRY)
    reach = best_sheet + climb_dir * cp.climb_delta
    outward = (reach > cp.sheet_max) | (reach < cp.sheet_min)
    climb_dir = jnp.where(to_try & outward, -climb_dir, climb_dir)
    # A finished trial starts the next one at once, measuring from this fix; so does the
    # end of the wait.
    next_trial = done | start
    # the boat's recent best speed on any heading: what a heading it is worth holding makes
    fading = cs.fast * (1.0 - dt / cp.fast_memory)

    new = dict(
        phase=jnp.where(start, SWEEP, jnp.where(done, phase_next, cs.phase)),
        sweep_idx=jnp.where(done & in_sweep, sweep_idx, cs.sweep_idx),
        climb_dir=jnp.where(done, climb_dir, cs.climb_dir),
        best_sheet=best_sheet,
        best_speed=jnp.where(done & (keep_best | (cs.phase == REF)), speed, cs.best_speed),
        trial_t=jnp.where(next_trial, 0.0, trial_t),
        mark_x=jnp.where(next_trial, gx, mark_x),
        mark_y=jnp.where(next_trial, gy, mark_y),
        mark_age=jnp.where(next_trial, 0.0, mark_age),
        **{k: jnp.where(next_trial, f0, f) for k, f, f0 in zip(FIT, fit, FIT_START, strict=True)},
        off_course_t=jnp.where(
            compass_ok, jnp.where(on_course, 0.0, cs.off_course_t + dt), cs.off_course_t
        ),
        fast=jnp.where(done, jnp.maximum(fading, speed), fading),
    )
    # A heading change restarts the search: wait for the boat to come on course, holding
    # the trim it had (best_sheet is kept), then sweep; or, for a close new target,
    # re-measure the trim at once.
    reset = dict(
        phase=jnp.where(keep, REF, WAIT),
        sweep_idx=0,
        climb_dir=1.0,
        best_sheet=cs.best_sheet,
        best_speed=-jnp.inf,
        trial_t=0.0,
        mark_x=gx,
        mark_y=gy,
        mark_age=0.0,
        **dict(zip(FIT, FIT_START, strict=True)),
        # a heading change does not reset it: a boat its sail holds cannot turn onto the
        # new heading either (and a stall check would otherwise reset it forever)
        off_course_t=cs.off_course_t,
        fast=fading,
    )
    return {k: jnp.where(restart, reset[k], v).astype(v.dtype) for k, v in new.items()}


def controller_step(cs: ControllerState, r, lookup: Lookup, cp: ControllerParams, dt):
    """One control tick of dt seconds. ``r`` is the sensors' `Readings`.

    Returns ``(ControllerState, ControllerOutput)``.
    """
    fix = r.gps_ok
    gx, gy = r.gps_x, r.gps_y
    # Where the boat is: the fix, or (dead_reckon, after a first fix) the last one carried
    # on along the compass at the speed the sail search last measured on this heading (else
    # the best recent one). Site and shore guards go on with it through a GPS outage; the
    # course check, the stall check and the sail search wait for fixes.
    reckoning = (cp.dead_reckon > 0.0) & ~fix & (cs.site >= 0)
    measured = jnp.isfinite(cs.best_speed) & (cs.best_speed > 0.0)
    run = jnp.where(r.compass_ok, jnp.where(measured, cs.best_speed, cs.fast) * dt, 0.0)
    px = jnp.where(reckoning, cs.dr_x + run * trig.cos(r.compass), gx).astype(cs.dr_x.dtype)
    py = jnp.where(reckoning, cs.dr_y + run * trig.sin(r.compass), gy).astype(cs.dr_y.dtype)
    located = fix | reckoning

    # 1-2. Site lookup, with hysteresis.
    margin = leaving_margin(lookup, cs.site, cp)
    site = jnp.where(located, site_with_margin(px, py, lookup, cs.site, margin), cs.site)
    site_changed = site != cs.site
    at = jnp.maximum(site, 0)
    count = lookup.counts[at]

    # 3. Course check on the heading held so far (at the site held so far).
    old_at = jnp.maximum(cs.site, 0)
    check_t = jnp.where(fix, cs.check_t + dt, cs.check_t)
    grace_over = fix & (cs.check_t < 0.0) & (check_t >= 0.0)
    due = fix & (check_t >= cp.check_window)
    # the course over ground is within check_tol of the heading iff the displacement's
    # projection on the heading is at least |displacement| cos(check_tol); no movement
    # at all is a miss
    dx, dy = gx - cs.check_x, gy - cs.check_y
    along = dx * lookup.east[old_at, cs.heading_idx] + dy * lookup.north[old_at, cs.heading_idx]
    dist = jnp.sqrt(dx * dx + dy * dy)
    missed = (along < dist * trig.cos(cp.check_tol)) | (dist == 0.0)
    # ... or on course but slow: far below what the boat made on its best recent heading
    missed = missed | (along < cp.check_slow * cs.fast * cp.check_window)
    # stall check: every stall_window of GPS time, a boat that moved less than
    # stall_speed * stall_window has no way on: its compass is the new estimate of the
    # wind's direction. During the grace period, a boat on its heading (by the compass)
    # has stalled on it (in irons): next heading. Off its heading it is still turning.
    old_target = lookup.headings[old_at, cs.heading_idx]
    on_old = r.compass_ok & (jnp.abs(wrap_pi(old_target - r.compass)) <= cp.sail_on_course)
    stall_t = jnp.where(fix, cs.stall_t + dt, cs.stall_t)
    window_due = fix & (stall_t >= cp.stall_window)
    stall_due = window_due & (cs.check_t < 0.0)
    sx, sy = gx - cs.stall_x, gy - cs.stall_y
    reach = cp.stall_speed * cp.stall_window
    slow = sx * sx + sy * sy < reach * reach
    stalled = slow & on_old
    # a boat that turned through more than irons_clear in the window was spinning (bearing
    # away, or round after it), not lying in irons: its compass says nothing of the wind
    steady = jnp.abs(wrap_pi(r.compass - cs.stall_heading)) <= cp.irons_clear
    no_way = window_due & slow & r.compass_ok & steady
    stalled_at, half = wind_estimate(cs.upwind, cs.upwind_half, cs.upwind_age, r.compass, cp)
    upwind = jnp.where(no_way, stalled_at, cs.upwind).astype(cs.upwind.dtype)
    upwind_half = jnp.where(no_way, half, cs.upwind_half).astype(cs.upwind_half.dtype)
    upwind_age = jnp.where(no_way, 0.0, cs.upwind_age + dt).astype(cs.upwind_age.dtype)
    known = upwind_age < cp.irons_memory
    # no way on while still turning toward the target: the boat could not tack through
    # the wind; with irons_tack 1 its next turns across the estimate go the long way round
    # (gybes) only after such a failure, with 0 always while the estimate is known, with
    # 2 never
    failed_tack = no_way & (jnp.abs(wrap_pi(old_target - r.compass)) > cp.sail_on_course)
    tack_age = jnp.where(failed_tack, 0.0, cs.tack_age + dt).astype(cs.tack_age.dtype)
    gybing = known & (cp.irons_tack < 2.0) & ((cp.irons_tack <= 0.0) | (tack_age < cp.irons_memory))
    clear = r.compass_ok & (jnp.abs(wrap_pi(r.compass - upwind)) > cp.irons_clear)
    bearing_away = (no_way | cs.bearing_away) & (upwind_age < cp.stall_window) & ~clear
    bearing_away = bearing_away & (cp.irons_memory > 0.0)
    # past the shore guard of the heading held (it would carry the boat onto land from
    # here): the next heading within its guard, if there is one away from the wind
    free = within_guard(px, py, lookup, at)
    beyond = False
    if free is not None:
        calm = free & away_from_wind(lookup.headings[at], count, upwind, known, cp)
        beyond = located & ~free[cs.heading_idx] & calm.any()
    switched = ((due & missed) | (stall_due & stalled) | beyond) & ~site_changed
    # back in the site it has just left, the boat takes the heading it held there
    resumed = (cp.resume > 0.0) & (site == cs.left_site)
    # a new site that lists (near enough) a heading that works keeps it: a beat holds its
    # tack across cells instead of trying each cell's first heading again
    gap = jnp.abs(wrap_pi(lookup.headings[at] - old_target))
    listed = (jnp.arange(gap.shape[-1]) < count) & (gap < cp.keep_heading)
    kept = site_changed & (cs.site >= 0) & on_old & listed.any()
    heading_idx = jnp.where(
        site_changed,
        jnp.where(
            kept, jnp.argmin(jnp.where(listed, gap, jnp.inf)), jnp.where(resumed, cs.left_idx, 0)
        ),
        jnp.where(switched, (cs.heading_idx + 1) % count, cs.heading_idx),
    ).astype(jnp.int32)
    left_site = jnp.where(site_changed, cs.site, cs.left_site).astype(jnp.int32)
    left_idx = jnp.where(site_changed, cs.heading_idx, cs.left_idx).astype(jnp.int32)
    restart = site_changed | switched
    heading_idx = jnp.where(
        restart,
        skip_upwind(lookup.headings[at], count, heading_idx, upwind, known, cp, free),
        heading_idx,
    ).astype(jnp.int32)
    check_t = jnp.where(restart, -cp.check_grace, jnp.where(due, 0.0, check_t))
    # With no grace period the checkpoint is the fix at the heading change itself.
    move_check = restart | grace_over | due
    check_x = jnp.where(move_check, px, cs.check_x)
    check_y = jnp.where(move_check, py, cs.check_y)
    move_stall = restart | window_due
    stall_t = jnp.where(move_stall, 0.0, stall_t)
    stall_x = jnp.where(move_stall, px, cs.stall_x)
    stall_y = jnp.where(move_stall, py, cs.stall_y)
    stall_heading = jnp.where(move_stall & r.compass_ok, r.compass, cs.stall_heading)

    # 4. Sail search toward the (possibly new) target.
    target = jnp.where(site >= 0, lookup.headings[at, heading_idx], 0.0).astype(gx.dtype)
    error = wrap_pi(target - r.compass)
    on_course = r.compass_ok & (jnp.abs(error) <= cp.sail_on_course)
    east = lookup.east[at, heading_idx]
    north = lookup.north[at, heading_idx]
    keep = (cs.site >= 0) & (jnp.abs(wrap_pi(target - old_target)) < cp.sail_keep)
    search = _sail_search(
        cs, fix, px, py, east, north, r.compass_ok, on_course, restart, keep, cp, dt
    )

    # 5. Rudder: PI on the heading error (the long way round, away from irons); the
    # integral restarts with the heading.
    steering = r.compass_ok & (site >= 0)
    turn = turn_error(error, r.compass, upwind, gybing, cp)
    integral = jnp.where(restart, 0.0, cs.rudder_i)
    integral = integrate_error(integral, turn, cp, dt, steering).astype(cs.rudder_i.dtype)
    rudder = jnp.where(steering, rudder_law(turn, cp, integral), cs.rudder).astype(cs.rudder.dtype)

    new = cs._replace(
        site=site.astype(jnp.int32),
        heading_idx=heading_idx,
        check_t=check_t.astype(cs.check_t.dtype),
        check_x=check_x,
        check_y=check_y,
        rudder=rudder,
        stall_t=stall_t.astype(cs.stall_t.dtype),
        stall_x=stall_x,
        stall_y=stall_y,
        stall_heading=stall_heading.astype(cs.stall_heading.dtype),
        rudder_i=integral,
        upwind=upwind,
        upwind_age=upwind_age,
        upwind_half=upwind_half,
        tack_age=tack_age,
        bearing_away=bearing_away,
        left_site=left_site,
        left_idx=left_idx,
        dr_x=px,
        dr_y=py,
        **search,
    )
    out = ControllerOutput(
        commands=Commands(rudder=rudder, sheet=sheet_command(new, cp)),
        site=new.site,
        heading_idx=new.heading_idx,
        phase=new.phase,
        target=target,
        site_changed=site_changed,
        heading_switched=switched,
        sweep_started=restart,
    )
    return new, out
