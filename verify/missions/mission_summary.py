"""The static summary `sailverify mission check` prints."""

from __future__ import annotations

from verify.missions.mission import CompiledMission


def _fmt_point(m, p):
    if m.frame == "lonlat":
        return f"{p[0]:.5f}, {p[1]:.5f}"
    return f"{p[0]:.0f}, {p[1]:.0f}"


def summary_lines(cm: CompiledMission) -> list[str]:
    m = cm.mission
    r = cm.land_sdf.values
    n_land = len(getattr(m.land, "geoms", [m.land])) if not m.land.is_empty else 0
    unit = "lon, lat" if m.frame == "lonlat" else "x, y m"
    origin = f", origin lon {m.origin[0]:.5f} lat {m.origin[1]:.5f}" if m.origin else ""
    heading = f", heading {m.start_heading_deg:g} deg" if m.start_heading_deg is not None else ""
    jitter = f", jitter {m.start_jitter_m:g} m" if m.start_jitter_m else ""
    point_col = f"point ({unit})"
    lines = [
        f"mission {m.name!r} ({m.path}): valid",
        f"  frame {m.frame}{origin}",
        f"  operating area {m.area.area / 1e6:.2f} km2, {n_land} land polygon(s),"
        f" hull margin {m.hull_margin_m:g} m",
        f"  clearance raster {r.shape[1]} x {r.shape[0]} at {m.resolution_m:g} m"
        f" ({r.nbytes / 1e6:.1f} MB), compiled in {cm.compile_s:.2f} s",
        f"  start ({_fmt_point(m, _given(m, m.start))}){heading}{jitter}",
        f"  target ({_fmt_point(m, _given(m, m.target))}), arrival radius {m.target_radius_m:g} m",
        f"  {'#':>2}  {'site':<22} {point_col:<24} {'cell km2':>9}  headings (deg, in order)",
    ]
    for i, (s, cell) in enumerate(zip(m.sites, cm.cells, strict=True)):
        hd = ", ".join(f"{h:g}" for h in s.headings_deg)
        if s.margin_m is not None:
            hd += f"  (margin {s.margin_m:g} m)"
        lines.append(
            f"  {i:>2}  {s.name:<22} {_fmt_point(m, s.given):<24} {cell.area / 1e6:9.3f}  {hd}"
        )
    lines.append(f"  sha256 {m.sha256}")
    return lines


def _given(m, p):
    """A local point back in the file's coordinates, for display."""
    if m.frame != "lonlat":
        return p
    from verify.missions.geography import Projection

    return Projection(*m.origin).to_geo(*p)
