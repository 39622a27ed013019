"""Export the on-board controller as C99 for the boat's microcontroller.

The paper's offline part ends with "generate the C code for the microcontroller" (section
3.1.1, step 4). `export_c` writes three files:

* ``sailverify_controller.h``: the API (``sv_init``, ``sv_step``) and its structs;
* ``sailverify_controller.c``: the same online controller as `model.controller`, line for
  line, in float32 (site lookup, heading fallback, sail search, rudder, course check,
  sensor-fault handling);
* ``sailverify_tables.h``: the mission's sites, headings (radians and their unit vectors)
  and the controller parameters as ``static const`` tables.

No heap, no globals that change, nothing beyond ``<math.h>`` and ``<stdint.h>``; sizes are
fixed at compile time. Every float constant is written as a hexadecimal float literal,
bit for bit the float32 the JAX controller uses, so the two compute with the same numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from verify import __version__

HEADER = """\
#ifndef SAILVERIFY_CONTROLLER_H
#define SAILVERIFY_CONTROLLER_H
/* The wind-independent Voronoi sailboat controller (Xiao, Sliwka, Jaulin 2011), exported
 * by sailverify __VERSION__ from mission "__NAME__" (sha256 __HASH__).
 * Call sv_init once, then sv_step every control tick with the latest sensor readings.
 * Angles in radians, counter-clockwise from east (x east, y north, metres).
 */
#include <stdint.h>

#define SV_N_SITES __N_SITES__
#define SV_MAX_HEADINGS __MAX_HEADINGS__

typedef struct {
    float gps_x, gps_y;  /* position fix, local metric frame (m) */
    int gps_ok;          /* nonzero: the fix is valid this tick */
    float compass;       /* heading (rad, counter-clockwise from east, in [-pi, pi)) */
    int compass_ok;      /* nonzero: the compass reading is valid this tick */
} sv_sensors;

typedef struct {
    float rudder;        /* rudder angle u1 (rad) */
    float sheet;         /* mainsheet length u2 (rad) */
    float target;        /* heading being steered (rad), for telemetry */
} sv_commands;

typedef struct {
    int32_t site, heading_idx, phase, sweep_idx;
    float climb_dir, best_sheet, best_speed, trial_t;
    float mark_x, mark_y, mark_age;
    float fit_n, fit_t, fit_tt, fit_p, fit_tp;
    float check_t, check_x, check_y, rudder;
    float off_course_t, stall_t, stall_x, stall_y, rudder_i;
    float stall_heading; /* compass at the start of the stall window (rad) */
    float upwind, upwind_age; /* compass at the last stall (rad), time since (s) */
    float upwind_half; /* how far off the wind that estimate may be (rad) */
    float tack_age; /* time since a stall while turning to the target: a failed tack (s) */
    int32_t bearing_away;     /* nonzero: the sheet is at SV_IRONS_SHEET to bear away */
    float fast;               /* best recent trial speed, any heading (m/s), fading */
    int32_t left_site, left_idx; /* the site left last, and the heading held there */
    float dr_x, dr_y; /* the position: the last fix, carried on by dead reckoning (m) */
} sv_state;

enum { SV_WAIT = 0, SV_SWEEP = 1, SV_TRY = 2, SV_REF = 3, SV_NO_SITE = -1 };

void sv_init(sv_state *s);
void sv_step(sv_state *s, const sv_sensors *in, float dt, sv_commands *out);

#endif
"""

SOURCE = """\
/* sailverify __VERSION__: on-board controller for mission "__NAME__" (sha256 __HASH__).
 * A transcription of model/controller.py; keep the two in step (a test runs both). */
#include <math.h>
#include "sailverify_controller.h"
#include "sailverify_tables.h"

static float wrap_pi(float a)
{
    /* (a + pi) floor-mod 2 pi - pi, as jax.numpy's remainder */
    float r = fmodf(a + SV_PI, SV_TWO_PI);
    if (r != 0.0f && r < 0.0f) {
        r += SV_TWO_PI;
    }
    return r - SV_PI;
}

static float clampf(float x, float lo, float hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

static float sheet_command(const sv_state *s)
{
    float step = (SV_SHEET_MAX - SV_SHEET_MIN) / (float)(SV_SWEEP_N - 1);
    if (s->bearing_away) {
        return SV_IRONS_SHEET; /* no way on a moment ago: bear away */
    }
    if (s->off_course_t >= SV_UNPIN_AFTER) {
        /* pinned off course: step through the sweep's sheets, one per trial period */
        const float period = SV_SAIL_SETTLE + SV_SAIL_DWELL;
        const int32_t k = (int32_t)floorf((s->off_course_t - SV_UNPIN_AFTER) / period);
        return SV_SHEET_MIN + step * (float)(k % SV_SWEEP_N);
    }
    if (s->phase == SV_SWEEP) {
        return SV_SHEET_MIN + step * (float)s->sweep_idx;
    }
    if (s->phase == SV_TRY) {
        return clampf(s->best_sheet + s->climb_dir * SV_CLIMB_DELTA, SV_SHEET_MIN, SV_SHEET_MAX);
    }
    return s->best_sheet;
}

static float rudder_law(float e, float integral)
{
    if (fabsf(e) > SV_HALF_PI) {
        return e >= 0.0f ? -SV_RUDDER_MAX : SV_RUDDER_MAX;
    }
    return -clampf(SV_RUDDER_GAIN * e + SV_RUDDER_KI * integral, -SV_RUDDER_MAX, SV_RUDDER_MAX);
}

static void mark(sv_state *s, float gx, float gy)
{
    s->mark_x = gx;
    s->mark_y = gy;
    s->mark_age = 0.0f;
    s->fit_n = 1.0f;
    s->fit_t = 0.0f;
    s->fit_tt = 0.0f;
    s->fit_p = 0.0f;
    s->fit_tp = 0.0f;
}

void sv_init(sv_state *s)
{
    s->site = SV_NO_SITE;
    s->heading_idx = 0;
    s->phase = SV_WAIT;
    s->sweep_idx = 0;
    s->climb_dir = 1.0f;
    s->best_sheet = 0.5f * (SV_SHEET_MIN + SV_SHEET_MAX);
    s->best_speed = -INFINITY;
    s->trial_t = 0.0f;
    mark(s, 0.0f, 0.0f);
    s->check_t = -SV_CHECK_GRACE;
    s->check_x = 0.0f;
    s->check_y = 0.0f;
    s->rudder = 0.0f;
    s->off_course_t = 0.0f;
    s->stall_t = 0.0f;
    s->stall_x = 0.0f;
    s->stall_y = 0.0f;
    s->stall_heading = 0.0f;
    s->rudder_i = 0.0f;
    s->upwind = 0.0f;
    s->upwind_age = INFINITY;
    s->upwind_half = 0.0f;
    s->tack_age = INFINITY;
    s->bearing_away = 0;
    s->fast = 0.0f;
    s->left_site = SV_NO_SITE;
    s->left_idx = 0;
    s->dr_x = 0.0f;
    s->dr_y = 0.0f;
}

static float site_d2(int32_t i, float x, float y)
{
    float dx = sv_points[i][0] - x, dy = sv_points[i][1] - y;
    return dx * dx + dy * dy;
}

/* the nearest site, but the current one is kept unless the nearest is the current
 * site's margin (sv_margins) metres nearer (no chatter along a cell edge) */
static int32_t site_with_margin(float x, float y, int32_t current)
{
    int32_t best = 0;
    float best_d2 = INFINITY;
    for (int32_t i = 0; i < SV_N_SITES; ++i) {
        float d2 = site_d2(i, x, y);
        if (d2 < best_d2) {
            best_d2 = d2;
            best = i;
        }
    }
    if (current < 0) {
        return best;
    }
    return sqrtf(best_d2) + sv_margins[current] < sqrtf(site_d2(current, x, y)) ? best : current;
}

/* whether heading k of site i may be held at (x, y): the fix lies at most the shore
 * guard's distance from the reference point in the guard's direction (sv_guard) */
static int within_guard(int32_t i, int32_t k, float x, float y)
{
    const float dx = x - sv_points[i][0], dy = y - sv_points[i][1];
    return dx * sv_guard[i][k][0] + dy * sv_guard[i][k][1] <= sv_guard[i][k][2];
}

/* the wind's estimate and its half-width (rad) after a stall with the bow at compass:
 * the middle of the overlap of this stall's arc (SV_IRONS_SPREAD either side of the
 * bow) and the known estimate's; else the bow itself */
static void wind_estimate(const sv_state *c, float compass, float *upwind, float *half)
{
    const float d = wrap_pi(c->upwind - compass);
    const float lo = fmaxf(-SV_IRONS_SPREAD, d - c->upwind_half);
    const float hi = fminf(SV_IRONS_SPREAD, d + c->upwind_half);
    if (SV_IRONS_SPREAD > 0.0f && c->upwind_age < SV_IRONS_MEMORY && lo <= hi) {
        *upwind = wrap_pi(compass + 0.5f * (lo + hi));
        *half = 0.5f * (hi - lo);
    } else {
        *upwind = compass;
        *half = SV_IRONS_SPREAD;
    }
}

/* whether heading k of site i is away from the wind's estimate (while it is known) */
static int away_from_wind(int32_t i, int32_t k, float upwind, int known)
{
    return !(known && fabsf(wrap_pi(sv_headings[i][k] - upwind)) < SV_IRONS_SKIP);
}

void sv_step(sv_state *s, const sv_sensors *in, float dt, sv_commands *out)
{
    const sv_state c = *s; /* the state at the start of the tick */
    const int fix = in->gps_ok != 0;
    /* where the boat is: the fix, or (dead reckoning, after a first fix) the last one
     * carried on along the compass at the speed last measured on this heading (else the
     * best recent one); the checks and the sail search wait for fixes */
    const int reckoning = SV_DEAD_RECKON > 0.0f && !fix && c.site >= 0;
    float gx = in->gps_x, gy = in->gps_y;
    if (reckoning) {
        const int measured = c.best_speed > 0.0f && c.best_speed < INFINITY;
        const float run = in->compass_ok ? (measured ? c.best_speed : c.fast) * dt : 0.0f;
        gx = c.dr_x + run * cosf(in->compass);
        gy = c.dr_y + run * sinf(in->compass);
    }
    const int located = fix || reckoning;
    s->dr_x = gx;
    s->dr_y = gy;

    /* 1-2. Site: the nearest reference point to the position. */
    const int32_t site = located ? site_with_margin(gx, gy, c.site) : c.site;
    const int site_changed = site != c.site;
    const int32_t at = site > 0 ? site : 0;

    /* 3. Course check of the heading held so far. */
    const int32_t old_at = c.site > 0 ? c.site : 0;
    float check_t = fix ? c.check_t + dt : c.check_t;
    const int grace_over = fix && c.check_t < 0.0f && check_t >= 0.0f;
    const int due = fix && check_t >= SV_CHECK_WINDOW;
    const float dx = gx - c.check_x, dy = gy - c.check_y;
    const float along = dx * sv_east[old_at][c.heading_idx] + dy * sv_north[old_at][c.heading_idx];
    const float dist = sqrtf(dx * dx + dy * dy);
    /* off course, not moved, or on course but far slower than the best recent heading */
    const int missed = along < dist * SV_CHECK_COS_TOL || dist == 0.0f
        || along < SV_CHECK_SLOW * c.fast * SV_CHECK_WINDOW;
    /* stall check: no way on over a window gives the wind's estimate (the compass); on
     * its heading during the grace period, the boat has stalled on it */
    float stall_t = fix ? c.stall_t + dt : c.stall_t;
    const int window_due = fix && stall_t >= SV_STALL_WINDOW;
    const int stall_due = window_due && c.check_t < 0.0f;
    const float sx = gx - c.stall_x, sy = gy - c.stall_y;
    const float reach = SV_STALL_SPEED * SV_STALL_WINDOW;
    const int slow = sx * sx + sy * sy < reach * reach;
    const float old_target = sv_headings[old_at][c.heading_idx];
    const float old_error = wrap_pi(old_target - in->compass);
    const int on_old = in->compass_ok != 0 && fabsf(old_error) <= SV_SAIL_ON_COURSE;
    const int stalled = slow && on_old;
    /* turned through more than irons_clear: spinning, not lying in irons */
    const int steady = fabsf(wrap_pi(in->compass - c.stall_heading)) <= SV_IRONS_CLEAR;
    const int no_way = window_due && slow && in->compass_ok != 0 && steady;
    /* no way on while still turning to the target: a tack that failed */
    s->tack_age = (no_way && !on_old) ? 0.0f : c.tack_age + dt;
    if (no_way) /* else the estimate stays as it was */
        wind_estimate(&c, in->compass, &s->upwind, &s->upwind_half);
    s->upwind_age = no_way ? 0.0f : c.upwind_age + dt;
    const int clear = in->compass_ok != 0
        && fabsf(wrap_pi(in->compass - s->upwind)) > SV_IRONS_CLEAR;
    s->bearing_away = (no_way || c.bearing_away) && s->upwind_age < SV_STALL_WINDOW && !clear
        && SV_IRONS_MEMORY > 0.0f;
    /* past the shore guard of the heading held: the next one within its guard, if one
     * is, away from the wind's estimate */
    const int known = s->upwind_age < SV_IRONS_MEMORY;
    int any_calm = 0;
    for (int32_t k = 0; k < sv_counts[at]; ++k) {
        const int calm = away_from_wind(at, k, s->upwind, known) && within_guard(at, k, gx, gy);
        any_calm = any_calm || calm;
    }
    const int beyond = located && !within_guard(at, c.heading_idx, gx, gy) && any_calm;
    const int switched = ((due && missed) || (stall_due && stalled) || beyond) && !site_changed;
    int32_t heading_idx = c.heading_idx;
    if (site_changed) {
        /* back in the site it has just left: the heading it held there */
        heading_idx = (SV_RESUME > 0.0f && site == c.left_site) ? c.left_idx : 0;
        if (c.site >= 0 && on_old) {
            /* a new site listing (near enough) the heading that works keeps it */
            int32_t nearest = 0;
            float gap = INFINITY;
            for (int32_t k = 0; k < sv_counts[at]; ++k) {
                const float g = fabsf(wrap_pi(sv_headings[at][k] - old_target));
                if (g < gap) {
                    gap = g;
                    nearest = k;
                }
            }
            if (gap < SV_KEEP_HEADING) {
                heading_idx = nearest;
            }
        }
        s->left_site = c.site;
        s->left_idx = c.heading_idx;
    } else if (switched) {
        heading_idx = (c.heading_idx + 1) % sv_counts[at];
    }
    const int restart = site_changed || switched;
    if (restart) {
        /* the first heading from here in the list's order that is away from the wind's
         * estimate and within its shore guard; else away from the wind; else this one */
        int32_t both = -1, ok_k = -1;
        for (int32_t j = 0; j < sv_counts[at]; ++j) {
            const int32_t k = (heading_idx + j) % sv_counts[at];
            const int ok = away_from_wind(at, k, s->upwind, known);
            both = (both < 0 && ok && within_guard(at, k, gx, gy)) ? k : both;
            ok_k = (ok_k < 0 && ok) ? k : ok_k;
        }
        heading_idx = both >= 0 ? both : ok_k >= 0 ? ok_k : heading_idx;
    }
    if (restart) {
        check_t = -SV_CHECK_GRACE;
    } else if (due) {
        check_t = 0.0f;
    }
    s->site = site;
    s->heading_idx = heading_idx;
    s->check_t = check_t;
    if (restart || grace_over || due) {
        s->check_x = gx;
        s->check_y = gy;
    }
    s->stall_t = (restart || window_due) ? 0.0f : stall_t;
    if (restart || window_due) {
        s->stall_x = gx;
        s->stall_y = gy;
        if (in->compass_ok) {
            s->stall_heading = in->compass;
        }
    }

    /* 4. Sail search toward the (possibly new) target. */
    const float target = site >= 0 ? sv_headings[at][heading_idx] : 0.0f;
    const float error = wrap_pi(target - in->compass);
    const int on_course = in->compass_ok != 0 && fabsf(error) <= SV_SAIL_ON_COURSE;
    const float east = sv_east[at][heading_idx], north = sv_north[at][heading_idx];
    const int keep = c.site >= 0 && fabsf(wrap_pi(target - old_target)) < SV_SAIL_KEEP;
    s->fast = c.fast * (1.0f - dt / SV_FAST_MEMORY);
    if (restart) {
        /* wait for the boat to come on course, holding its trim (best_sheet kept), or
         * re-measure the trim at once when the new target is close to the old one */
        s->phase = keep ? SV_REF : SV_WAIT; /* off_course_t carries on */
        s->sweep_idx = 0;
        s->climb_dir = 1.0f;
        s->best_speed = -INFINITY;
        s->trial_t = 0.0f;
        mark(s, gx, gy);
    } else {
        const int waiting = c.phase == SV_WAIT;
        const int take = fix && !waiting;
        if (in->compass_ok) { /* time off course; held while the compass is out */
            s->off_course_t = on_course ? 0.0f : c.off_course_t + dt;
        }
        float mark_age = c.mark_age + dt;
        const float p = (gx - c.mark_x) * east + (gy - c.mark_y) * north;
        const float trial_t = take ? c.trial_t + dt : c.trial_t;
        float fn = c.fit_n, ft = c.fit_t, ftt = c.fit_tt, fp = c.fit_p, ftp = c.fit_tp;
        if (take) {
            fn = c.fit_n + 1.0f;
            ft = c.fit_t + mark_age;
            ftt = c.fit_tt + mark_age * mark_age;
            fp = c.fit_p + p;
            ftp = c.fit_tp + mark_age * p;
        }
        s->trial_t = trial_t;
        s->mark_age = mark_age;
        s->fit_n = fn;
        s->fit_t = ft;
        s->fit_tt = ftt;
        s->fit_p = fp;
        s->fit_tp = ftp;
        if (take && c.trial_t < SV_SAIL_SETTLE && trial_t >= SV_SAIL_SETTLE) {
            mark(s, gx, gy); /* settled: the measurement starts here */
        }
        if (waiting && fix && on_course) {
            s->phase = SV_SWEEP; /* on course at last: the sweep begins at this fix */
            s->trial_t = 0.0f;
            mark(s, gx, gy);
        } else if (take && trial_t >= SV_SAIL_SETTLE + SV_SAIL_DWELL) {
            /* a trial ends: least-squares speed along the target since the mark */
            const float den = s->fit_n * s->fit_tt - s->fit_t * s->fit_t;
            const float age = s->mark_age > dt ? s->mark_age : dt;
            const float speed = den > 0.0f
                ? (s->fit_n * s->fit_tp - s->fit_t * s->fit_p) / den
                : p / age;
            const float held = sheet_command(&c);
            s->fast = s->fast > speed ? s->fast : speed;
            const int better = speed > c.best_speed;
            if (c.phase == SV_SWEEP) {
                if (better) {
                    s->best_sheet = held;
                    s->best_speed = speed;
                }
                /* much slower than the best: past it, looser sheets are slower still */
                const int past = SV_SWEEP_STOP > 0.0f && c.best_speed > 0.0f
                    && speed < SV_SWEEP_STOP * c.best_speed;
                s->sweep_idx = c.sweep_idx + 1;
                s->phase = (s->sweep_idx >= SV_SWEEP_N || past) ? SV_TRY : SV_SWEEP;
            } else if (c.phase == SV_TRY) {
                if (better) {
                    s->best_sheet = held;
                    s->best_speed = speed;
                } else {
                    s->climb_dir = -c.climb_dir;
                    s->phase = SV_REF;
                }
            } else { /* SV_REF: refresh the best's speed, then try again */
                s->best_speed = speed;
                s->phase = SV_TRY;
            }
            if (s->phase == SV_TRY) {
                /* at a limit of the sheet, climb the other way */
                const float reach_sheet = s->best_sheet + s->climb_dir * SV_CLIMB_DELTA;
                if (reach_sheet > SV_SHEET_MAX || reach_sheet < SV_SHEET_MIN) {
                    s->climb_dir = -s->climb_dir;
                }
            }
            s->trial_t = 0.0f;
            mark(s, gx, gy); /* the next trial measures from this fix */
        }
    }

    /* 5. Rudder: PI with conditional integration; held without a compass. The long way
     * round when the short way would pass through the wind's estimate. */
    float integral = restart ? 0.0f : c.rudder_i;
    if (in->compass_ok && site >= 0) {
        const float d = wrap_pi(s->upwind - in->compass);
        const int away = s->upwind_age < SV_IRONS_MEMORY && SV_IRONS_TACK < 2.0f
            && (SV_IRONS_TACK <= 0.0f || s->tack_age < SV_IRONS_MEMORY)
            && d * error >= 0.0f
            && fabsf(d) <= fabsf(error) && fabsf(error) > SV_SAIL_ON_COURSE;
        const float turn = away ? (error >= 0.0f ? error - SV_TWO_PI : error + SV_TWO_PI) : error;
        const float grown = integral + turn * dt;
        if (fabsf(turn) <= SV_HALF_PI
            && fabsf(SV_RUDDER_GAIN * turn + SV_RUDDER_KI * grown) <= SV_RUDDER_MAX) {
            integral = grown;
        }
        s->rudder = rudder_law(turn, integral);
    }
    s->rudder_i = integral;
    out->rudder = s->rudder;
    out->sheet = sheet_command(s);
    out->target = target;
}
"""


def _f(x) -> str:
    """A float32 as an exact C hexadecimal float literal."""
    v = float(np.float32(x))
    if v == float("inf"):
        return "INFINITY"
    return f"{v.hex()}f"


def tables_text(cm, cp, name: str, sha: str) -> str:
    """The generated tables header for a compiled mission and controller parameters."""
    import jax.numpy as jnp

    from model.controller import make_lookup

    # no guards: every distance inf, so that every heading is always within its guard
    none = (np.zeros(cm.headings.shape), np.full(cm.headings.shape, np.inf))
    lk = make_lookup(
        cm.points, cm.headings, cm.counts, jnp.float32, margins=cm.margins, guard=cm.guards or none
    )
    margins = cm.leaving_margins(cp)
    guard = np.asarray(lk.guard)
    pts, hd, ea, no = (np.asarray(a) for a in (lk.points, lk.headings, lk.east, lk.north))
    counts = np.asarray(lk.counts)
    # cos(check_tol) exactly as the JAX controller computes it in float32
    cos_tol = np.asarray(jnp.cos(jnp.float32(cp.check_tol)))
    rows = lambda a: ",\n".join("    {" + ", ".join(_f(v) for v in r) + "}" for r in a)  # noqa: E731
    lines = [
        f'/* Generated by sailverify {__version__} from mission "{name}" (sha256 {sha}).',
        " * Do not edit: run `sailverify export-c` again. */",
        "#ifndef SAILVERIFY_TABLES_H",
        "#define SAILVERIFY_TABLES_H",
        "",
        f"#define SV_PI {_f(np.pi)}",
        f"#define SV_TWO_PI {_f(2 * np.pi)}",
        f"#define SV_HALF_PI {_f(0.5 * np.pi)}",
        f"#define SV_RUDDER_GAIN {_f(cp.rudder_gain)}",
        f"#define SV_RUDDER_MAX {_f(cp.rudder_max)}",
        f"#define SV_SHEET_MIN {_f(cp.sheet_min)}",
        f"#define SV_SHEET_MAX {_f(cp.sheet_max)}",
        f"#define SV_SWEEP_N {int(cp.sweep_n)}",
        f"#define SV_SWEEP_STOP {_f(cp.sweep_stop)}",
        f"#define SV_CLIMB_DELTA {_f(cp.climb_delta)}",
        f"#define SV_SAIL_ON_COURSE {_f(cp.sail_on_course)}",
        f"#define SV_SAIL_SETTLE {_f(cp.sail_settle)}",
        f"#define SV_SAIL_DWELL {_f(cp.sail_dwell)}",
        f"#define SV_CHECK_GRACE {_f(cp.check_grace)}",
        f"#define SV_CHECK_WINDOW {_f(cp.check_window)}",
        f"#define SV_CHECK_COS_TOL {_f(cos_tol)}",
        f"#define SV_UNPIN_AFTER {_f(cp.unpin_after)}",
        f"#define SV_STALL_WINDOW {_f(cp.stall_window)}",
        f"#define SV_STALL_SPEED {_f(cp.stall_speed)}",
        f"#define SV_SAIL_KEEP {_f(cp.sail_keep)}",
        f"#define SV_RUDDER_KI {_f(cp.rudder_ki)}",
        f"#define SV_IRONS_MEMORY {_f(cp.irons_memory)}",
        f"#define SV_KEEP_HEADING {_f(cp.keep_heading)}",
        f"#define SV_IRONS_TACK {_f(cp.irons_tack)}",
        f"#define SV_IRONS_SHEET {_f(cp.irons_sheet)}",
        f"#define SV_IRONS_CLEAR {_f(cp.irons_clear)}",
        f"#define SV_IRONS_SKIP {_f(cp.irons_skip)}",
        f"#define SV_IRONS_SPREAD {_f(cp.irons_spread)}",
        f"#define SV_CHECK_SLOW {_f(cp.check_slow)}",
        f"#define SV_FAST_MEMORY {_f(cp.fast_memory)}",
        f"#define SV_RESUME {_f(cp.resume)}",
        f"#define SV_DEAD_RECKON {_f(cp.dead_reckon)}",
        "",
        "/* reference points (m) of the sites, in order */",
        f"static const float sv_points[SV_N_SITES][2] = {{\n{rows(pts)}\n}};",
        "/* headings (rad, counter-clockwise from east), tried in order; 0 past the count */",
        f"static const float sv_headings[SV_N_SITES][SV_MAX_HEADINGS] = {{\n{rows(hd)}\n}};",
        "/* their unit vectors: cos and sin of each heading */",
        f"static const float sv_east[SV_N_SITES][SV_MAX_HEADINGS] = {{\n{rows(ea)}\n}};",
        f"static const float sv_north[SV_N_SITES][SV_MAX_HEADINGS] = {{\n{rows(no)}\n}};",
        "static const int32_t sv_counts[SV_N_SITES] = {" + ", ".join(map(str, counts)) + "};",
        "/* hysteresis of leaving each site (m): another site must be this much nearer */",
        "static const float sv_margins[SV_N_SITES] = {" + ", ".join(map(_f, margins)) + "};",
        "/* each heading's shore guard: the unit vector (east, north) and the distance (m)",
        " * from the reference point past which the heading is given up */",
        "static const float sv_guard[SV_N_SITES][SV_MAX_HEADINGS][3] = {\n"
        + ",\n".join(
            "    {" + ", ".join("{" + ", ".join(map(_f, g)) + "}" for g in site) + "}"
            for site in guard
        )
        + "\n};",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def _fill(text: str, **values) -> str:
    for k, v in values.items():
        text = text.replace(f"__{k}__", str(v))
    return text


def export_c(cm, folder) -> list[Path]:
    """Write the three files for a compiled mission into ``folder``; returns their paths."""
    from verify.atomic import atomic_path

    m = cm.mission
    folder = Path(folder)
    values = dict(
        VERSION=__version__,
        NAME=m.name.replace('"', "'"),
        HASH=m.sha256,
        N_SITES=len(m.sites),
        MAX_HEADINGS=cm.headings.shape[1],
    )
    files = {
        "sailverify_controller.h": _fill(HEADER, **values),
        "sailverify_controller.c": _fill(SOURCE, **values),
        "sailverify_tables.h": tables_text(cm, m.controller, values["NAME"], m.sha256),
    }
    paths = []
    for name, text in files.items():
        with atomic_path(folder / name) as tmp:
            tmp.write_text(text)
        paths.append(folder / name)
    return paths
