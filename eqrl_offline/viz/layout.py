"""What a recording shows and where: the entity paths under each method's root, the series' colours and names, and
the blueprint the recording is saved with.

Per method, one column on the shared time line, top to bottom:
    camera                    the scene camera (replayed sim frames, or the dataset's own frames)
    K and C                   schedule/{K, C}: what the policy spent, a marker at every query t_j
    difficulty                difficulty/{s, q_std}: the signed signal s(o) and the critic-ensemble std, own axis
    NFE against the budget    budget/{nfe_running, lower, upper, success}: ΣK/ΣC so far against the band (Eq. 6)
    queries | actions         a table of (t, K, C, L, s, q_std) per query, and the executed (and expert) actions
and, beside the methods, one 3D view of every method's end-effector path, coloured by s(o).
"""

from __future__ import annotations

# (name, rgb) per series; viz/browser.py looks for the K and NFE colours in a screenshot to tell a drawn plot
SERIES = {
    "schedule/K": ("K (denoising steps)", (230, 120, 0)),
    "schedule/C": ("C (executed actions)", (30, 110, 220)),
    "difficulty/s": ("s(o), signed difficulty", (200, 30, 60)),
    "difficulty/q_std": ("q_std, critic std", (130, 60, 200)),
    "budget/nfe_running": ("running NFE  ΣK/ΣC", (20, 150, 60)),
    "budget/lower": ("budget band, lower", (140, 140, 140)),
    "budget/upper": ("budget band, upper", (90, 90, 90)),
    "budget/success": ("success so far", (20, 20, 20)),
}
STEPPED = ("schedule/K", "schedule/C", "difficulty/s", "difficulty/q_std", "budget/nfe_running")  # set at queries
MARKED = ("schedule/K", "schedule/C")  # a marker at each query time


def root_of(method: str) -> str:
    """An entity-path root for a method name (``fixed:3,10`` -> ``fixed_3_10``)."""
    return method.replace(":", "_").replace(",", "_").replace("/", "_").replace("@", "_")


def series_styles(root: str, skip: tuple[str, ...] = ()) -> list[tuple[str, list]]:
    """(entity path, [archetypes]) to log once, statically, so each series has its name, colour and step shape; the
    series in ``skip`` (no data in this trace) get none, so they stay out of the recording."""
    import rerun as rr

    out = []
    for path, (name, rgb) in SERIES.items():
        if path in skip:
            continue
        parts = [rr.SeriesLines(colors=[rgb], names=[name], widths=[2.0],
                                interpolation_mode="StepAfter" if path in STEPPED else None)]
        if path in MARKED:
            parts.append(rr.SeriesPoints(colors=[rgb], markers=["circle"], marker_sizes=[3.0], names=[name]))
        out.append((f"{root}/{path}", parts))
    return out


def blueprint(roots: list[str], titles: list[str] | None = None, frames: int | None = None, fps: float = 80.0):
    """Methods side by side, one column each (see the module doc), and the 3D paths of all of them on the right.
    ``frames``: the longest episode's length, so every plot spans the same steps 0..frames on the ``frame`` timeline
    (the one the viewer opens on)."""
    import rerun as rr
    import rerun.blueprint as rrb

    titles = titles or roots
    span = None if frames is None else rr.TimeRange(start=rr.TimeRangeBoundary.absolute(seq=0),
                                                    end=rr.TimeRangeBoundary.absolute(seq=max(frames - 1, 1)))
    shared = {"axis_x": rrb.TimeAxis(view_range=span)}  # one stretch of the time line for all
    cols = []
    for r, title in zip(roots, titles, strict=True):
        cols.append(rrb.Vertical(
            rrb.Spatial2DView(origin=f"{r}/camera", name=f"{title}: camera"),
            rrb.TimeSeriesView(origin=f"{r}/schedule", name=f"{title}: K and C", **shared),
            rrb.TimeSeriesView(origin=f"{r}/difficulty", name=f"{title}: difficulty s(o), q_std", **shared),
            rrb.TimeSeriesView(origin=f"{r}/budget", name=f"{title}: running NFE against the budget",
                               axis_y=rrb.ScalarAxis(range=(0.0, 1.05)), **shared),
            rrb.Tabs(rrb.TextLogView(origin=f"{r}/queries", name=f"{title}: queries",
                                     columns=rrb.TextLogColumns(timeline_columns=["frame"], text_log_columns=["body"])),
                     rrb.TimeSeriesView(origin=f"{r}/actions", name=f"{title}: actions", **shared)),
            row_shares=[3, 2, 2, 2, 2],
        ))
    eye = rrb.EyeControls3D(position=(0.0, 0.05, 0.75), look_target=(0.0, 0.65, 0.05), eye_up=(0.0, 0.0, 1.0))
    cols.append(rrb.Spatial3DView(origin="/", contents=[f"{r}/world/**" for r in roots], name="end-effector paths",
                                  eye_controls=eye))  # Meta-World's table seen from in front of the robot
    return rrb.Blueprint(rrb.Horizontal(*cols, column_shares=[3] * len(roots) + [2]),
                         rrb.TimePanel(timeline="frame", fps=fps, state="collapsed"), collapse_panels=True)
