"""The viewer layout stored in every recording: an overview tab (2D panels, 3D view, metric
plots, info), a tab of secondary depth and error maps, a "boundaries" tab (where the model is
wrong at object boundaries), a "refinement" tab (how the stages and heads refine one another), a
tab per decoder stage, and the app's own time and memory per frame."""
from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

from chadet_viz import entities as paths
from chadet_viz.entities import EFFECTS, HEAD_MAPS, KNOCKOUT, REFINEMENT_METRICS
from chadet_viz.logger import CHANGE_MAP_PIXELS, HEAD_MAP_PIXELS, DisplayRanges, Layout, StageLayout, metric_title, pooling

#: Wider than this (KITTI is 3.5:1), images stack in one column rather than a 2x2 grid.
_WIDE_ASPECT = 2.0
_HEAD_MAP_TITLES = {"max_weight": "max weight", "entropy": "entropy", "query": "query weights, q0 ... side by side",
                    "output": "output |CrossAtt|", KNOCKOUT: "knock-out change"}
_SEQUENTIAL = rrb.TensorScalarMapping(colormap=rr.components.Colormap.Viridis)
_DIVERGING = rrb.TensorScalarMapping(colormap=rr.components.Colormap.CyanToYellow)
_EFFECT_TITLES = {"direct": "direct contribution", "knockout": "knock-out change"}


def build_blueprint(layout: Layout, image_size: tuple[int, int], scene_depth: float,
                    active_tab: str = "overview") -> rrb.Blueprint:
    """The default layout for a recording with `layout`'s content of (height, width) images.

    Args:
        scene_depth: typical depth of the scene (m), to place the 3D view's eye.
        active_tab: the tab shown first, by name ("overview", "boundaries", "refinement", ...).
    """
    ranges = DisplayRanges.for_domain(layout.domain)
    tabs: list[rrb.Container] = [_overview(layout, image_size, scene_depth), _depth_tab(layout, image_size, ranges),
                                 _boundaries_tab(layout, image_size), _refinement_tab(layout, image_size, ranges)]
    tabs += [_stage_tab(stage, layout.knockouts, image_size, ranges) for stage in layout.stages]
    tabs.append(_diagnostics_tab())
    return rrb.Blueprint(
        # By index: rerun matches a tab's name only when the tab is a view.
        rrb.Tabs(*tabs, active_tab=_tab_index(tabs, active_tab)),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded"),
    )


def _tab_index(tabs: list[rrb.Container], name: str) -> int:
    names = [str(tab.name) for tab in tabs]
    if name not in names:
        raise ValueError(f"no tab named {name!r}: the tabs are {', '.join(names)}")
    return names.index(name)


def _image_panels(views: list[rrb.View], image_size: tuple[int, int], name: str) -> rrb.Container:
    height, width = image_size
    if width / height > _WIDE_ASPECT:
        return rrb.Vertical(*views, name=name)
    return rrb.Grid(*views, grid_columns=2, name=name)


def _overview(layout: Layout, image_size: tuple[int, int], scene_depth: float) -> rrb.Container:
    error = (rrb.Spatial2DView(name="absolute error (m)", origin=paths.ABS_ERROR) if layout.ground_truth
             else rrb.Spatial2DView(name="sparse-to-dense", origin=paths.SPARSE_TO_DENSE))
    panels = _image_panels([
        rrb.Spatial2DView(name="RGB", origin=paths.CAMERA, contents=[paths.RGB, paths.QUERIES]),
        rrb.Spatial2DView(name="sparse input", origin=paths.SPARSE),
        rrb.Spatial2DView(name="prediction", origin=paths.PREDICTION),
        error,
    ], image_size, "images")
    # Back-projected depth images would bury the point cloud: the 3D view shows the cloud, the
    # camera with its image, the LiDAR / VO points and the trajectory.
    hidden = [paths.PREDICTION, paths.GROUND_TRUTH, paths.SPARSE_TO_DENSE, paths.COMPARE, paths.BOUNDARIES,
              paths.QUERIES, paths.QUERY_WINDOWS]
    # World = first camera (x right, y down, z forward): look over the camera's shoulder.
    # A map is seen from higher up and further back, so that the drive ahead fits.
    up, back, ahead = (0.5, 0.4, 0.6) if layout.map else (0.1, 0.15, 0.3)
    eye = rrb.EyeControls3D(position=(0.0, -up * scene_depth, -back * scene_depth),
                            look_target=(0.0, 0.0, ahead * scene_depth), eye_up=(0.0, -1.0, 0.0))
    # The trajectory and the map are logged a piece per frame and shown from the first frame up
    # to the cursor; everything else shows the cursor's frame only.
    history = rrb.VisibleTimeRanges(timeline=paths.TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                    end=rrb.TimeRangeBoundary.cursor_relative())
    accumulated = [paths.TRAJECTORY, *([paths.MAP] if layout.map else [])]
    view_3d = rrb.Spatial3DView(name="3D", origin=paths.WORLD, eye_controls=eye,
                                contents=["+ $origin/**", *(f"- {p}" for p in hidden)],
                                overrides={f"/{path}": history for path in accumulated})
    plots = rrb.Grid(*(rrb.TimeSeriesView(name=metric_title(m), origin=paths.metric_path(m))
                       for m in layout.metrics), grid_columns=2, name="metrics")
    side = rrb.Vertical(view_3d, plots, rrb.TextDocumentView(name="info", origin=paths.INFO),
                        row_shares=[3, 2, 1])
    return rrb.Horizontal(panels, side, column_shares=[3, 2], name="overview")


def _depth_tab(layout: Layout, image_size: tuple[int, int], ranges: DisplayRanges) -> rrb.Container:
    views: list[rrb.View] = [rrb.Spatial2DView(name="prediction", origin=paths.PREDICTION)]
    if layout.sparse_to_dense:
        views.append(rrb.Spatial2DView(name="sparse-to-dense", origin=paths.SPARSE_TO_DENSE))
    if layout.ground_truth:
        views += [rrb.Spatial2DView(name="ground truth", origin=paths.GROUND_TRUTH),
                  rrb.Spatial2DView(name="absolute error (m)", origin=paths.ABS_ERROR),
                  rrb.Spatial2DView(name="relative error", origin=paths.REL_ERROR),
                  rrb.Spatial2DView(name="outliers", origin=paths.OUTLIERS),
                  rrb.Spatial2DView(name="error at object boundaries (m)", origin=paths.BOUNDARY_ERROR)]
    if layout.compare:
        views += [rrb.Spatial2DView(name="compared model", origin=paths.COMPARE),
                  rrb.TensorView(name=f"prediction - compared (m, ±{ranges.difference:g})", origin=paths.DIFFERENCE,
                                 scalar_mapping=_DIVERGING)]
    return rrb.Grid(*views, grid_columns=2 if len(views) > 3 else 1, name="depth & errors")


def _boundaries_tab(layout: Layout, image_size: tuple[int, int]) -> rrb.Container:
    """Where the model is wrong at object boundaries: the boundaries over the RGB with the query
    pixels and their windows, the boundary error, zooms of the worst region, boundary metrics
    over time, error by distance and the worst frames."""
    rgb = rrb.Spatial2DView(name=f"RGB, object boundaries from {layout.boundary_source}, query windows",
                            origin=paths.CAMERA,
                            contents=[paths.RGB, paths.BOUNDARIES, paths.QUERIES, paths.QUERY_WINDOWS])
    left: list[rrb.View | rrb.Container] = [rgb]
    right: list[rrb.View] = []
    if layout.ground_truth:
        left.append(rrb.Spatial2DView(name="error at object boundaries (m)", origin=paths.BOUNDARY_ERROR))
        zooms = ["rgb", "ground_truth", "prediction", "error"]
        if layout.compare:
            zooms += ["compare", "compare_error"]
        left.append(rrb.Grid(*(rrb.Spatial2DView(name=f"worst region: {kind.replace('_', ' ')}", origin=paths.zoom_path(kind))
                               for kind in zooms), grid_columns=2 if layout.compare else 4))
        right += [rrb.TimeSeriesView(name=metric_title(m), origin=paths.metric_path(m))
                  for m in ("RMSE_boundary", "RMSE_interior")]
        right += [rrb.BarChartView(name=f"{m} by depth band (mm; x: metres)", origin=paths.band_path(m))
                  for m in ("RMSE", "MAE")]
        right.append(rrb.TextLogView(name="worst frames (boundary RMSE)", origin=paths.WORST_FRAMES))
    right.append(rrb.TextDocumentView(name="run summary", origin=paths.SUMMARY))
    return rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*right), column_shares=[3, 2], name="boundaries")


def _refinement_tab(layout: Layout, image_size: tuple[int, int], ranges: DisplayRanges) -> rrb.Container:
    """How the stages and heads refine one another: each stage's own error over time (coarse to
    fine in one plot per metric), each stage's heads' contributions as bars, the chain cut."""
    rows: list[rrb.View | rrb.Container] = []
    if layout.ground_truth and layout.stage_strides:
        rows.append(rrb.Grid(*(rrb.TimeSeriesView(name=f"{metric_title(m)} per stage, coarse to fine",
                                                  origin=f"refinement/{m.lower()}",
                                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom))
                               for m in REFINEMENT_METRICS), grid_columns=2))
    effects = [e for e in EFFECTS if e == "direct" or layout.knockouts]
    for effect in effects:
        rows.append(rrb.Horizontal(*(
            rrb.BarChartView(name=f"stage {k} (stride {stride}): {_EFFECT_TITLES[effect]} per head, mean |change| mm "
                                  f"(boundary red, interior grey)", origin=f"refinement/stage_{k}/{effect}")
            for k, stride in enumerate(layout.stage_strides))))
    if layout.knockouts:
        factor = pooling(image_size, CHANGE_MAP_PIXELS)
        rows.append(rrb.Horizontal(
            rrb.BarChartView(name="chain cut: mean |change| mm (boundary, interior)", origin=paths.CHAIN_CUT,
                             contents=["$origin"]),
            rrb.TensorView(name=f"chain cut change (m, ±{ranges.knockout:g}{_pooled_note(factor)})",
                           origin=f"{paths.CHAIN_CUT}/change", scalar_mapping=_DIVERGING)))
    rows.append(rrb.TextDocumentView(name="run summary", origin=paths.SUMMARY))
    return rrb.Vertical(*rows, name="refinement")


def _pooled_note(factor: int) -> str:
    return f"; means of {factor}x{factor}" if factor > 1 else ""


def _stage_tab(stage: StageLayout, knockouts: bool, image_size: tuple[int, int], ranges: DisplayRanges) -> rrb.Container:
    """The stage's depth above a grid of its heads: one column per head in chain order, one row
    per map, so reading a row left to right shows each head refining the previous one. Maps are
    float tensors (hover for the value)."""
    kinds = [*HEAD_MAPS, KNOCKOUT] if knockouts else list(HEAD_MAPS)
    feature = (-(-image_size[0] // stage.stride), -(-image_size[1] // stage.stride))
    notes = {kind: _pooled_note(pooling(feature, HEAD_MAP_PIXELS)) for kind in HEAD_MAPS}
    notes[KNOCKOUT] = f"m, ±{ranges.knockout:g}{_pooled_note(pooling(image_size, CHANGE_MAP_PIXELS))}"
    notes["query"] = ""

    def title(head: int, kind: str) -> str:
        note = notes[kind].lstrip("; ")
        return f"head {head}: {_HEAD_MAP_TITLES[kind]}" + (f" ({note})" if note else "")

    grid = rrb.Grid(
        *(rrb.TensorView(name=title(head, kind), origin=paths.head_path(stage.index, head, kind),
                         scalar_mapping=_DIVERGING if kind == KNOCKOUT else _SEQUENTIAL)
          for kind in kinds for head in stage.heads),
        grid_columns=len(stage.heads),
    )
    depth = rrb.Spatial2DView(name=f"stage {stage.index} depth (stride {stage.stride})",
                              origin=paths.stage_depth_path(stage.index))
    return rrb.Vertical(depth, grid, row_shares=[1, len(kinds)],
                        name=f"stage {stage.index} (stride {stage.stride}, window {stage.window})")


def _diagnostics_tab() -> rrb.Container:
    return rrb.Vertical(
        rrb.TimeSeriesView(name="wall time per frame (ms)", origin=paths.FRAME_MS),
        rrb.TimeSeriesView(name="resident memory (MB)", origin=paths.RSS_MB),
        rrb.TimeSeriesView(name="open files", origin=paths.OPEN_FILES),
        name="app diagnostics",
    )
