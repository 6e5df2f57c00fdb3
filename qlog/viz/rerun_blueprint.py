"""The layout a qlog recording opens in: the 3D flight beside tabs of plots, one tab per part."""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from fnmatch import fnmatch
from typing import Any

from qlog.viz.rerun_recording import rr

rrb = rr.blueprint

FLIGHT_TABS: tuple[tuple[str, tuple[tuple[str, tuple[str, ...]], ...]], ...] = (
    ("IMU", (("gyro rad/s", ("imu*/gyro_b_rad_s",)), ("accel m/s^2", ("imu*/accel_b_m_s2",)))),
    ("Rotors", (("rotor speed RPM", ("motors*/rpm",)), ("command", ("motors*/command_norm",)))),
    ("Motion", (("position m (ENU)", ("odometry*/pos_w_m", "reference*/pos_w_m")),
                ("velocity m/s (ENU)", ("odometry*/vel_w_m_s", "reference*/vel_w_m_s")),
                ("attitude deg", ("odometry*/euler_deg",)), ("body rates rad/s", ("odometry*/rate_b_rad_s",)))),
    ("Residuals", (("residual accel m/s^2", ("residual/accel_m_s2",)),)),
    ("Power", (("thrust", ("thrust*/thrust_n", "thrust*/thrust_norm")), ("battery V", ("battery*/voltage_v",)),
               ("battery A", ("battery*/current_a",)))),
)
"""Tab -> views -> entity patterns (relative to the flight root); a view without data is left out."""

DEFAULT_FLIGHT_ENTITIES = ("imu/gyro_b_rad_s", "imu/accel_b_m_s2", "imu_notch/gyro_b_rad_s",
                           "imu_notch/accel_b_m_s2", "motors/rpm", "odometry/pos_w_m", "reference/pos_w_m",
                           "odometry/vel_w_m_s", "odometry/euler_deg", "odometry/rate_b_rad_s")


def make_blueprint(parts: Mapping[str, Sequence[str]], entities: Collection[str] = ()) -> Any:
    """The recording's layout: 3D view on the left, tabs of time series and pipeline parts on the right.

    Parameters
    ----------
    parts : part kind ("flight", "spectrogram", "notch", "model", "gap") -> entity roots
        (``Recording.parts``)
    entities : the logged entity paths (``Recording.rows``); views are made only for data
        that is there. Empty: the flight's standard streams are assumed.
        Without parts the viewer's automatic layout is used.

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    entities = [e.strip("/") for e in entities]
    tabs: list[Any] = []
    spatial = None
    for root in parts.get("flight", ()):
        spatial = rrb.Spatial3DView(origin=f"{root}/world", name="3D" if spatial is None else f"3D {root}")
        tabs += _flight_tabs(root, entities)
    for kind, builder in (("spectrogram", _spectrogram), ("notch", _notch), ("model", _model), ("gap", _gap)):
        roots = list(parts.get(kind, ()))
        if roots:
            tabs.append(builder(roots, entities))
    for root in parts.get("flight", ()):
        tabs.append(rrb.TextDocumentView(origin=f"{root}/info", name="Info"))
    panels = (rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
              rrb.TimePanel(state="expanded"))
    sides: list[rrb.Container | rrb.View] = [] if spatial is None else [spatial]
    if tabs:
        sides.append(rrb.Tabs(*tabs, active_tab=0))
    if not sides:
        return rrb.Blueprint(*panels, auto_layout=True, auto_views=True)
    top = sides[0] if len(sides) == 1 else rrb.Horizontal(*sides, column_shares=[2, 3])
    return rrb.Blueprint(top, *panels)


def _flight_tabs(root: str, entities: Sequence[str]) -> list[Any]:
    rel = [e[len(root) + 1:] for e in entities if e.startswith(root + "/")] or list(DEFAULT_FLIGHT_ENTITIES)
    tabs = []
    for tab, views in FLIGHT_TABS:
        made = []
        for title, patterns in views:
            contents = sorted(f"{root}/{r}" for r in rel if any(fnmatch(r, p) for p in patterns))
            if contents:
                made.append(rrb.TimeSeriesView(origin="/", contents=contents, name=title))
        if made:
            tabs.append(rrb.Vertical(*made, name=tab))
    return tabs


def _under(root: str, entities: Sequence[str], suffix: str = "") -> list[str]:
    return sorted(e for e in entities if e.startswith(root + "/") and e.endswith(suffix))


def _spectrogram(roots: Sequence[str], entities: Sequence[str]) -> Any:
    views = []
    for root in roots:
        axis = root.rsplit("/", 1)[-1]
        image = rrb.Spatial2DView(origin=root, contents=["$origin/image", "$origin/lines", "$origin/lines_aliased",
                                                         "$origin/cursor"], name=f"{axis} PSD")
        harmonics = rrb.TimeSeriesView(origin=f"{root}/harmonics", name=f"{axis} rotor harmonics Hz")
        views.append(rrb.Vertical(image, harmonics, row_shares=[3, 1], name=axis if len(roots) > 1 else "Spectrogram"))
    return views[0] if len(views) == 1 else rrb.Tabs(*views, name="Spectrogram")


def _notch(roots: Sequence[str], entities: Sequence[str]) -> Any:
    views = []
    for root in roots:
        mag, phase = _under(root, entities, "/magnitude_db"), _under(root, entities, "/phase_deg")
        if not mag and not phase:
            views.append(rrb.BarChartView(origin=root, name="filter response"))
            continue
        if mag:
            views.append(rrb.BarChartView(origin="/", contents=mag, name="magnitude dB vs Hz"))
        if phase:
            views.append(rrb.BarChartView(origin="/", contents=phase, name="phase deg vs Hz"))
    return rrb.Vertical(*views, name="Filters")


def _model(roots: Sequence[str], entities: Sequence[str]) -> Any:
    tabs = []
    for root in roots:
        axes = [e for e in _under(root, entities) if e.count("/") == root.count("/") + 1]
        views = [rrb.TimeSeriesView(origin=e, name=f"{e.rsplit('/', 1)[-1]}: measured vs predicted") for e in axes]
        name = root.split("/", 1)[-1] if len(roots) > 1 else "Models"
        tabs.append(rrb.Vertical(*(views or [rrb.TimeSeriesView(origin=root)]), name=name))
    return tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, name="Models")


def _gap(roots: Sequence[str], entities: Sequence[str]) -> Any:
    root = roots[0]
    axes = [e for e in _under(root, entities) if e.count("/") == root.count("/") + 1
            and e.rsplit("/", 1)[-1] not in ("effects", "log")]
    plots = [rrb.TimeSeriesView(origin=e, name=f"residual {e.rsplit('/', 1)[-1]}: before vs after") for e in axes]
    text: list[rrb.View] = [rrb.TextDocumentView(origin=f"{root}/effects", name="named effects")]
    if f"{root}/log" in entities:
        text.append(rrb.TextLogView(origin=f"{root}/log", name="effects over time"))
    return rrb.Horizontal(rrb.Vertical(*(plots or [rrb.TimeSeriesView(origin=root)])), rrb.Vertical(*text),
                          column_shares=[3, 2], name="Gap")

