"""Scalar reference: one full step (wind, sensors, controller, dynamics) in plain Python.

Written from the paper (section 2.3 for the boat, 3.1.2 and 3.2 for the controller) and
from the controller's specification in `model.controller`'s docstring, with floats,
``math`` and ``if`` statements, and without importing any of the JAX code, so that the
tests compare two independent implementations. It is slow on purpose: clarity first.

State and parameters are plain dicts with the same field names as the JAX pytrees; the
noise of a step is a dict of floats. Angles are radians, math convention.
"""

from __future__ import annotations

import math

WAIT, SWEEP, TRY, REF = 0, 1, 2, 3


def _wrap(a):
    """Angle to [-pi, pi)."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a < 0.0:
        a += 2.0 * math.pi
    return a - math.pi


# --- boat (section 2.3) -----------------------------------------------------------------


def boat_derivatives(s, u1, u2, a, psi, wave, p):
    """Paper's equations; returns dict of d/dt of x, y, theta, v, omega."""
    theta, v, omega = s["theta"], s["v"], s["omega"]
    gamma = math.cos(theta - psi) + math.cos(u2)
    if gamma <= 0.0:
        # Slack: the sail lies in the wind (delta_s = pi - theta + psi) and pulls nothing.
        delta_s = math.pi - theta + psi
        f_s = 0.0
    else:
        side = 1.0 if math.sin(theta - psi) >= 0.0 else -1.0  # sign(0) taken as +1
        delta_s = side * u2
        f_s = p["p4"] * a * math.sin(theta - psi + delta_s)
    f_r = p["p5"] * v * math.sin(u1)
    return {
        "x": v * math.cos(theta) + p["p1"] * a * math.cos(psi),
        "y": v * math.sin(theta) + p["p1"] * a * math.sin(psi),
        "theta": omega,
        "v": (f_s * math.sin(delta_s) - f_r * math.sin(u1) - p["p2"] * v) / p["p9"],
        "omega": (
            f_s * (p["p6"] - p["p7"] * math.cos(delta_s))
            - p["p8"] * f_r * math.cos(u1)
            - p["p3"] * omega
            + p["p11"] * wave
        )
        / p["p10"],
    }


def boat_step(s, u1, u2, a, psi, wave, p, dt):
    d = boat_derivatives(s, u1, u2, a, psi, wave, p)
    out = {k: s[k] + dt * d[k] for k in ("x", "y", "theta", "v", "omega")}
    out["theta"] = _wrap(out["theta"])
    return out


# --- wind -------------------------------------------------------------------------------


def _ou(x, sigma, tau, dt, n):
    decay = math.exp(-dt / tau)
    return x * decay + sigma * math.sqrt(1.0 - decay * decay) * n


def wind_step(w, p, dt, n_shift, n_gust):
    return {
        "shift": _ou(w["shift"], p["shift_sigma"], p["shift_tau"], dt, n_shift),
        "gust": _ou(w["gust"], p["gust_sigma"], p["gust_tau"], dt, n_gust),
    }


# --- sensors ----------------------------------------------------------------------------


def _chain(ok, u, rate, mean, dt):
    if ok:
        return u >= 1.0 - math.exp(-rate * dt)
    return u < 1.0 - math.exp(-dt / mean)


def sense(st, boat, p, dt, n):
    gps_ok = _chain(st["gps_ok"], n["gps_u"], p["gps_dropout_rate"], p["gps_outage_mean"], dt)
    compass_ok = _chain(
        st["compass_ok"], n["compass_u"], p["compass_dropout_rate"], p["compass_outage_mean"], dt
    )
    readings = {
        "gps_x": boat["x"] + p["gps_sigma"] * n["gps_nx"],
        "gps_y": boat["y"] + p["gps_sigma"] * n["gps_ny"],
        "gps_ok": gps_ok,
        "compass": _wrap(boat["theta"] + p["compass_bias"] + p["compass_sigma"] * n["compass_n"]),
        "compass_ok": compass_ok,
    }
    return readings, {"gps_ok": gps_ok, "compass_ok": compass_ok}


# --- controller (section 3.1.2) ---------------------------------------------------------


def controller_init(cp):
    return {
        "site": -1,
        "heading_idx": 0,
        "phase": WAIT,
        "sweep_idx": 0,
        "climb_dir": 1.0,
        "best_sheet": 0.5 * (cp["sheet_min"] + cp["sheet_max"]),
        "best_speed": -math.inf,
        "trial_t": 0.0,
        "mark_x": 0.0,
        "mark_y": 0.0,
        "mark_age": 0.0,
        **_fit_start(),
        "check_t": -cp["check_grace"],
        "check_x": 0.0,
        "check_y": 0.0,
        "rudder": 0.0,
        "off_course_t": 0.0,
        "stall_t": 0.0,
        "stall_x": 0.0,
        "stall_y": 0.0,
        "stall_heading": 0.0,
        "rudder_i": 0.0,
        "upwind": 0.0,
        "upwind_age": math.inf,
        "upwind_half": 0.0,
        "tack_age": math.inf,
        "bearing_away": False,
        "fast": 0.0,
        "left_site": -1,
        "left_idx": 0,
        "dr_x": 0.0,
        "dr_y": 0.0,
    }


def held_sheet(c, cp):
    """Sheet held in the current phase of the search."""
    if c["bearing_away"]:
        return cp["irons_sheet"]  # no way on a moment ago: bear away
    if c["off_course_t"] >= cp["unpin_after"]:
        # pinned off course: step through the sweep's sheets, one per trial period
        period = cp["sail_settle"] + cp["sail_dwell"]
        k = math.floor((c["off_course_t"] - cp["unpin_after"]) / period) % cp["sweep_n"]
        return cp["sheet_min"] + (cp["sheet_max"] - cp["sheet_min"]) / (cp["sweep_n"] - 1) * k
    if c["phase"] == SWEEP:
        return (
            cp["sheet_min"]
            + (cp["sheet_max"] - cp["sheet_min"]) / (cp["sweep_n"] - 1) * c["sweep_idx"]
        )
    if c["phase"] == TRY:
        s = c["best_sheet"] + c["climb_dir"] * cp["climb_delta"]
        return min(max(s, cp["sheet_min"]), cp["sheet_max"])
    return c["best_sheet"]


def _fit_start():
    """Least-squares sums holding just the mark: one fix at t = 0 with progress 0."""
    return {"fit_n": 1.0, "fit_t": 0.0, "fit_tt": 0.0, "fit_p": 0.0, "fit_tp": 0.0}


def _mark(c, gx, gy):
    c["mark_x"], c["mark_y"], c["mark_age"] = gx, gy, 0.0
    c.update(_fit_start())


def _fitted_speed(c, p, dt):
    """Slope of progress against time since the mark; two-point if it cannot be fitted."""
    n, st, stt = c["fit_n"], c["fit_t"], c["fit_tt"]
    den = n * stt - st * st
    if den > 0.0:
        return (n * c["fit_tp"] - st * c["fit_p"]) / den
    return p / max(c["mark_age"], dt)


def _restart_search(c, gx, gy, keep_trim):
    # best_sheet is kept: it is the trim held while the boat turns onto the new heading
    # (or, for a close new heading, re-measured at once).
    c.update(
        phase=REF if keep_trim else WAIT,
        sweep_idx=0,
        climb_dir=1.0,
        best_speed=-math.inf,
        trial_t=0.0,
    )
    _mark(c, gx, gy)


def _wind_estimate(c, compass, cp):
    """(estimate, half-width) of the wind's direction after a stall with the bow at
    ``compass`` (rad): the middle of the overlap of this stall's arc (``irons_spread``
    either side of the bow) and the known estimate's, else the bow itself."""
    if cp["irons_spread"] > 0.0 and c["upwind_age"] < cp["irons_memory"]:
        d = _wrap(c["upwind"] - compass)
        lo = max(-cp["irons_spread"], d - c["upwind_half"])
        hi = min(cp["irons_spread"], d + c["upwind_half"])
        if lo <= hi:
            return _wrap(compass + 0.5 * (lo + hi)), 0.5 * (hi - lo)
    return compass, cp["irons_spread"]


def _within_guard(table, site, k, gx, gy):
    """Whether heading k of ``site`` may be held at (gx, gy): the fix lies at most the
    guard's distance from the reference point in its direction (``table["guards"]``: per
    site None or [(direction rad, distance m), ...])."""
    g = (table.get("guards") or [None] * len(table["points"]))[site]
    if g is None:
        return True
    a, dist = g[k]
    px, py = table["points"][site]
    return (gx - px) * math.cos(a) + (gy - py) * math.sin(a) <= dist


def controller_step(c, r, table, cp, dt):
    """One tick. ``table`` = {"points": [(x, y)...], "headings": [[...]...]} (ragged lists).

    Returns (new state, output dict).
    """
    c = dict(c)
    away_before = c["bearing_away"]  # the sheet of a trial that ends here was held with this
    fix = r["gps_ok"]
    gx, gy = r["gps_x"], r["gps_y"]
    points, headings = table["points"], table["headings"]
    # Without a fix (dead_reckon, after a first fix): the position carried on from the
    # last one along the compass, at the speed last measured on this heading (else the
    # best recent one); the site and the shore guards use it, the checks and the sail
    # search wait for fixes.
    reckoning = cp["dead_reckon"] > 0.0 and not fix and c["site"] >= 0
    if reckoning:
        best = c["best_speed"]
        speed = best if math.isfinite(best) and best > 0.0 else c["fast"]
        run = speed * dt if r["compass_ok"] else 0.0
        gx = c["dr_x"] + run * math.cos(r["compass"])
        gy = c["dr_y"] + run * math.sin(r["compass"])
    located = fix or reckoning
    c["dr_x"], c["dr_y"] = gx, gy

    # Site: nearest reference point (first one on ties), kept unless the nearest is more
    # than the current site's margin (its own, or site_margin) nearer than the current one.
    old_site = c["site"]
    site = old_site
    if located:
        best, nearest = math.inf, -1
        for i, (px, py) in enumerate(points):
            d2 = (px - gx) ** 2 + (py - gy) ** 2
            if d2 < best:
                best, nearest = d2, i
        if old_site < 0:
            site = nearest
        else:
            px, py = points[old_site]
            here = math.sqrt((px - gx) ** 2 + (py - gy) ** 2)
            own = (table.get("margins") or [None] * len(points))[old_site]
            margin = cp["site_margin"] if own is None or math.isnan(own) else own
            if math.sqrt(best) + margin < here:
                site = nearest
    site_changed = site != old_site
    c_heading_before = c["heading_idx"]

    # Course check of the heading held so far.
    switched = False
    grace_over = due = False
    window_due = no_way = failed_tack = False
    # the heading held so far (site 0's list before the first site, as the JAX step has it)
    held = headings[max(old_site, 0)][c_heading_before]
    on_held = r["compass_ok"] and abs(_wrap(held - r["compass"])) <= cp["sail_on_course"]
    if fix:
        prev = c["check_t"]
        c["check_t"] = prev + dt
        grace_over = prev < 0.0 <= c["check_t"]
        due = c["check_t"] >= cp["check_window"]
        c["stall_t"] += dt
        window_due = c["stall_t"] >= cp["stall_window"]
        stall_due = prev < 0.0 and window_due
        # no way on: moved less than stall_speed over the window
        sx, sy = gx - c["stall_x"], gy - c["stall_y"]
        limit = cp["stall_speed"] * cp["stall_window"]
        slow = sx * sx + sy * sy < limit * limit
        # turned through more than irons_clear: spinning, not lying in irons
        steady = abs(_wrap(r["compass"] - c["stall_heading"])) <= cp["irons_clear"]
        no_way = window_due and slow and r["compass_ok"] and steady
        if no_way:  # the bow lies near the wind: remember where
            c["upwind"], c["upwind_half"] = _wind_estimate(c, r["compass"], cp)
        # no way on while still turning to the target: a tack that failed
        failed_tack = no_way and not on_held
        on_old = False
        if stall_due and not site_changed and r["compass_ok"]:
            old_heading = headings[old_site][c["heading_idx"]]
            on_old = abs(_wrap(old_heading - r["compass"])) <= cp["sail_on_course"]
        if stall_due and not site_changed and on_old and slow:
            switched = True  # stalled on its heading
        if due and not site_changed and not switched:
            # course over ground within check_tol of the heading? (no movement: a miss)
            dx, dy = gx - c["check_x"], gy - c["check_y"]
            dist = math.hypot(dx, dy)
            if dist == 0.0:
                switched = True
            else:
                cog = math.atan2(dy, dx)
                target = headings[old_site][c["heading_idx"]]
                switched = abs(_wrap(cog - target)) > cp["check_tol"]
                # on course, but far slower than the boat's best recent heading
                along = dx * math.cos(target) + dy * math.sin(target)
                slow = along < cp["check_slow"] * c["fast"] * cp["check_window"]
                switched = switched or slow
    if located and not site_changed and not switched and site >= 0:
        # past the shore guard of the heading held: the next one within its guard, if
        # one is, away from the wind's estimate
        known = (0.0 if no_way else c["upwind_age"] + dt) < cp["irons_memory"]
        upwind = c["upwind"]  # this tick's estimate (set above)
        if not _within_guard(table, site, c["heading_idx"], gx, gy) and any(
            _within_guard(table, site, k, gx, gy)
            and not (known and abs(_wrap(h - upwind)) < cp["irons_skip"])
            for k, h in enumerate(headings[site])
        ):
            switched = True
    if site_changed:
        # back in the site it has just left: the heading it held there
        resumed = cp["resume"] > 0.0 and site == c["left_site"]
        first = c["left_idx"] if resumed else 0
        if old_site >= 0 and on_held:
            # a new site listing (near enough) the heading that works keeps it
            gaps = [abs(_wrap(h - held)) for h in headings[site]]
            nearest = min(range(len(gaps)), key=gaps.__getitem__)
            if gaps[nearest] < cp["keep_heading"]:
                first = nearest
        c["left_site"], c["left_idx"] = old_site, c["heading_idx"]
        c["heading_idx"] = first
    elif switched:
        c["heading_idx"] = (c["heading_idx"] + 1) % len(headings[site])
    restart = site_changed or switched
    c["upwind_age"] = 0.0 if no_way else c["upwind_age"] + dt
    c["tack_age"] = 0.0 if failed_tack else c["tack_age"] + dt
    if restart:
        # the first heading from here in the list's order that is away from the wind's
        # estimate and within its shore guard; else away from the wind; else this one
        hs, first = headings[site], c["heading_idx"]
        order = [(first + j) % len(hs) for j in range(len(hs))]
        known = c["upwind_age"] < cp["irons_memory"]
        ok = [not (known and abs(_wrap(hs[k] - c["upwind"])) < cp["irons_skip"]) for k in order]
        free = [_within_guard(table, site, k, gx, gy) for k in order]
        c["heading_idx"] = next(
            (k for k, o, f in zip(order, ok, free, strict=True) if o and f),
            next((k for k, o in zip(order, ok, strict=True) if o), first),
        )
    if restart:
        c["check_t"] = -cp["check_grace"]
    elif due:
        c["check_t"] = 0.0
    if restart or grace_over or due:
        c["check_x"], c["check_y"] = gx, gy
    if restart or window_due:
        c["stall_t"], c["stall_x"], c["stall_y"] = 0.0, gx, gy
        if r["compass_ok"]:
            c["stall_heading"] = r["compass"]
    clear = r["compass_ok"] and abs(_wrap(r["compass"] - c["upwind"])) > cp["irons_clear"]
    c["bearing_away"] = (
        (no_way or c["bearing_away"])
        and c["upwind_age"] < cp["stall_window"]
        and not clear
        and cp["irons_memory"] > 0.0
    )
    old_target = headings[old_site][c_heading_before] if old_site >= 0 else None
    c["site"] = site

    target = headings[site][c["heading_idx"]] if site >= 0 else 0.0
    error = _wrap(target - r["compass"])

    # Sail search (and the boat's recent best speed, fading).
    c["fast"] *= 1.0 - dt / cp["fast_memory"]
    if restart:
        keep_trim = old_target is not None and abs(_wrap(target - old_target)) < cp["sail_keep"]
        _restart_search(c, gx, gy, keep_trim)
    else:
        c["mark_age"] += dt
        off_before = c["off_course_t"]  # the trial that ends here was held with this
        if c["phase"] == WAIT:
            if fix and r["compass_ok"] and abs(error) <= cp["sail_on_course"]:
                c["phase"] = SWEEP
                c["trial_t"] = 0.0
                _mark(c, gx, gy)
        elif fix:
            # progress along the target since the mark, fitted against real time
            t = c["mark_age"]
            p = (gx - c["mark_x"]) * math.cos(target) + (gy - c["mark_y"]) * math.sin(target)
            c["fit_n"] += 1.0
            c["fit_t"] += t
            c["fit_tt"] += t * t
            c["fit_p"] += p
            c["fit_tp"] += t * p
            prev = c["trial_t"]
            c["trial_t"] = prev + dt
            if prev < cp["sail_settle"] <= c["trial_t"]:
                _mark(c, gx, gy)
            if c["trial_t"] >= cp["sail_settle"] + cp["sail_dwell"]:
                speed = _fitted_speed(c, p, dt)
                c["fast"] = max(c["fast"], speed)
                sheet = held_sheet(
                    {**c, "off_course_t": off_before, "bearing_away": away_before}, cp
                )
                if c["phase"] == SWEEP:
                    # much slower than the best: past it, the looser sheets are slower still
                    best = c["best_speed"]
                    past = cp["sweep_stop"] > 0.0 and best > 0.0 and speed < cp["sweep_stop"] * best
                    if speed > best:
                        c["best_sheet"], c["best_speed"] = sheet, speed
                    c["sweep_idx"] += 1
                    if c["sweep_idx"] >= cp["sweep_n"] or past:
                        c["phase"] = TRY
                elif c["phase"] == TRY:
                    if speed > c["best_speed"]:
                        c["best_sheet"], c["best_speed"] = sheet, speed
                    else:
                        c["climb_dir"] = -c["climb_dir"]
                        c["phase"] = REF
                else:  # REF: refresh the best's speed, then try again
                    c["best_speed"] = speed
                    c["phase"] = TRY
                if c["phase"] == TRY:
                    # at a limit of the sheet an outward step would repeat the same sheet
                    reach = c["best_sheet"] + c["climb_dir"] * cp["climb_delta"]
                    if reach > cp["sheet_max"] or reach < cp["sheet_min"]:
                        c["climb_dir"] = -c["climb_dir"]
                c["trial_t"] = 0.0
                _mark(c, gx, gy)

    if not restart and r["compass_ok"]:  # time off course; held while the compass is out
        on = abs(error) <= cp["sail_on_course"]
        c["off_course_t"] = 0.0 if on else c["off_course_t"] + dt

    # Rudder: PI, the integral restarting with the heading and growing only while the
    # command it gives stays within the rudder's limits (anti-windup).
    if restart:
        c["rudder_i"] = 0.0
    if r["compass_ok"] and site >= 0:
        # the long way round when the short way would pass through the wind's estimate
        turn = error
        d = _wrap(c["upwind"] - r["compass"])
        if (
            c["upwind_age"] < cp["irons_memory"]
            and cp["irons_tack"] < 2.0
            and (cp["irons_tack"] <= 0.0 or c["tack_age"] < cp["irons_memory"])
            and d * error >= 0.0
            and abs(d) <= abs(error)
            and abs(error) > cp["sail_on_course"]
        ):
            turn = error - 2.0 * math.pi if error >= 0.0 else error + 2.0 * math.pi
        if abs(turn) > 0.5 * math.pi:
            rudder = -cp["rudder_max"] if turn >= 0.0 else cp["rudder_max"]
        else:
            grown = c["rudder_i"] + turn * dt
            if abs(cp["rudder_gain"] * turn + cp["rudder_ki"] * grown) <= cp["rudder_max"]:
                c["rudder_i"] = grown
            u = cp["rudder_gain"] * turn + cp["rudder_ki"] * c["rudder_i"]
            rudder = -min(max(u, -cp["rudder_max"]), cp["rudder_max"])
        c["rudder"] = rudder

    out = {
        "rudder": c["rudder"],
        "sheet": held_sheet(c, cp),
        "site": c["site"],
        "heading_idx": c["heading_idx"],
        "phase": c["phase"],
        "target": target,
        "site_changed": site_changed,
        "heading_switched": switched,
        "sweep_started": restart,
    }
    return c, out


# --- the wind vane and the line follower (Jaulin and Le Bars) -------------------------


def sense_vane(st, psi, p, dt, n):
    """The vane: outage chain, then the reading (frozen from ``stuck_at`` on)."""
    ok = _chain(st["ok"], n["vane_u"], p["dropout_rate"], p["outage_mean"], dt)
    t = st["t"] + dt
    if t >= p["stuck_at"]:
        value = st["last"]
    else:
        value = _wrap(psi + p["bias"] + p["sigma"] * n["vane_n"])
    return {"vane": value, "vane_ok": ok}, {"ok": ok, "last": value, "t": t}


def line_init():
    return {
        "site": -1,
        "leg": 0,
        "q": 1.0,
        "x": 0.0,
        "y": 0.0,
        "fixed": False,
        "wind": 0.0,
        "rudder": 0.0,
        "beating": False,
    }


def _sign(v):
    return (v > 0.0) - (v < 0.0)


def line_step(c, r, vane, route, lp):
    """One tick of the line follower; route = {"waypoints": [(x, y)...], "points": [...]}."""
    c = dict(c)
    if r["gps_ok"]:
        c["x"], c["y"], c["fixed"] = r["gps_x"], r["gps_y"], True
    if vane["vane_ok"]:
        c["wind"] = vane["vane"]
    m, psi, wps = (c["x"], c["y"]), c["wind"], route["waypoints"]
    aided = lp["tack_aid"] > 0.5
    leg = c["leg"]
    a, b = wps[leg], wps[leg + 1]
    past = (b[0] - a[0]) * (m[0] - b[0]) + (b[1] - a[1]) * (m[1] - b[1]) > 0.0
    if c["fixed"] and past and leg < len(wps) - 2:
        leg += 1
        a, b = wps[leg], wps[leg + 1]
    norm = math.hypot(b[0] - a[0], b[1] - a[1])
    u = ((b[0] - a[0]) / norm, (b[1] - a[1]) / norm)
    e = u[0] * (m[1] - a[1]) - u[1] * (m[0] - a[0])
    phi = math.atan2(u[1], u[0])
    nominal = phi - 2.0 * lp["gamma_inf"] / math.pi * math.atan(e / lp["corridor"])
    cz = math.cos(lp["close_hauled"])
    beat = math.cos(psi - nominal) + cz < 0.0 or (
        abs(e) < lp["corridor"] and math.cos(psi - phi) + cz < 0.0
    )
    q_old = c["q"]
    if c["fixed"] and abs(e) > lp["corridor"] / 2.0:
        c["q"] = float(_sign(e))
    elif aided and beat and not c["beating"] and r["compass_ok"]:
        # the tack the boat is on: is its bow clockwise of the wind's eye?
        c["q"] = 1.0 if _wrap(r["compass"] - psi - math.pi) < 0.0 else -1.0
    if beat:
        theta_bar = _wrap(math.pi + psi - c["q"] * lp["close_hauled"])
    else:
        theta_bar = _wrap(nominal)
    tacking = False
    if r["compass_ok"]:
        d = r["compass"] - theta_bar
        if math.cos(d) >= 0.0:
            c["rudder"] = lp["rudder_max"] * math.sin(d)
        else:
            c["rudder"] = lp["rudder_max"] * _sign(math.sin(d))
        turn, eye = _wrap(-d), _wrap(psi + math.pi - r["compass"])
        if aided and eye * turn > 0.0 and abs(eye) < abs(turn):  # through the wind
            if abs(turn) <= lp["tack_turn_max"]:
                tacking = True
            else:
                c["rudder"] = lp["rudder_max"] * _sign(turn)
    if not c["fixed"]:
        c["rudder"] = 0.0
    trim = r["compass"] if lp["trim_to_heading"] > 0.5 and r["compass_ok"] else theta_bar
    k = math.log(math.pi / (2.0 * lp["sail_beta"])) / math.log(2.0)
    sheet = min(math.pi / 2.0 * ((math.cos(psi - trim) + 1.0) / 2.0) ** k, lp["sheet_max"])
    if tacking:
        sheet = lp["sheet_max"]
    site = c["site"]
    if c["fixed"]:
        pts = route["points"]
        site = min(range(len(pts)), key=lambda i: (pts[i][0] - m[0]) ** 2 + (pts[i][1] - m[1]) ** 2)
    out = {
        "rudder": c["rudder"],
        "sheet": sheet,
        "site": site,
        "heading_idx": leg,
        "phase": WAIT,
        "target": theta_bar,
        "site_changed": site != c["site"] and c["site"] >= 0,
        "heading_switched": c["q"] != q_old,
        "sweep_started": False,
    }
    c["site"], c["leg"], c["beating"] = site, leg, beat
    return c, out


# --- the full step ----------------------------------------------------------------------


def step(state, noise, params, dt):
    """state = {"boat", "wind", "sensors", "ctrl"}; params = {"boat", "wind", "sensors",
    "controller", "table"}; noise = {"gps_nx", "gps_ny", "gps_u", "compass_n", "compass_u",
    "wave", "wind_shift", "wind_gust"}. Returns (new state, info). For the line follower,
    params also has "vane" and "route" (in place of "table"), state "vane", and noise
    "vane_n", "vane_u"."""
    wp = params["wind"]
    wind = wind_step(state["wind"], wp, dt, noise["wind_shift"], noise["wind_gust"])
    a = max(wp["a0"] + wind["gust"], 0.0)
    psi = wp["psi0"] + wind["shift"]
    readings, sensors = sense(state["sensors"], state["boat"], params["sensors"], dt, noise)
    new = {}
    if params.get("vane") is not None:  # the line follower, with its vane
        seen, new["vane"] = sense_vane(state["vane"], psi, params["vane"], dt, noise)
        ctrl, out = line_step(state["ctrl"], readings, seen, params["route"], params["controller"])
        readings = {**readings, **seen}
    else:
        ctrl, out = controller_step(
            state["ctrl"], readings, params["table"], params["controller"], dt
        )
    boat = boat_step(
        state["boat"], out["rudder"], out["sheet"], a, psi, noise["wave"], params["boat"], dt
    )
    new.update({"boat": boat, "wind": wind, "sensors": sensors, "ctrl": ctrl})
    return new, {"readings": readings, "control": out, "a": a, "psi": psi}
