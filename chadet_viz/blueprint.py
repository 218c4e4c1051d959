"""The viewer layout stored in every recording: an overview tab (2D panels, 3D view, metric
plots, info), a tab of secondary depth and error maps, a tab per decoder stage, and the app's
own time and memory per frame."""
from __future__ import annotations

import rerun.blueprint as rrb

from chadet_viz import entities as paths
from chadet_viz.entities import HEAD_MAPS, KNOCKOUT
from chadet_viz.logger import Layout, StageLayout, metric_title

#: Wider than this (KITTI is 3.5:1), images stack in one column rather than a 2x2 grid.
_WIDE_ASPECT = 2.0
_HEAD_MAP_TITLES = {"max_weight": "max weight", "entropy": "entropy", "query": "query weights",
                    "output": "output |CrossAtt|", KNOCKOUT: "knock-out change"}


def build_blueprint(layout: Layout, image_size: tuple[int, int], scene_depth: float) -> rrb.Blueprint:
    """The default layout for a recording with `layout`'s content of (height, width) images.

    Args:
        scene_depth: typical depth of the scene (m), to place the 3D view's eye.
    """
    tabs: list[rrb.Container] = [_overview(layout, image_size, scene_depth), _depth_tab(layout, image_size)]
    tabs += [_stage_tab(stage, layout.knockouts) for stage in layout.stages]
    tabs.append(_diagnostics_tab())
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded"),
    )


def _image_panels(views: list[rrb.View], image_size: tuple[int, int], name: str) -> rrb.Container:
    height, width = image_size
    if width / height > _WIDE_ASPECT:
        return rrb.Vertical(*views, name=name)
    return rrb.Grid(*views, grid_columns=2, name=name)


def _overview(layout: Layout, image_size: tuple[int, int], scene_depth: float) -> rrb.Container:
    error = (rrb.Spatial2DView(name="absolute error (m)", origin=paths.ABS_ERROR) if layout.ground_truth
             else rrb.Spatial2DView(name="sparse-to-dense", origin=paths.SPARSE_TO_DENSE))
    panels = _image_panels([
        rrb.Spatial2DView(name="RGB", origin=paths.CAMERA, contents=[paths.RGB, paths.QUERY]),
        rrb.Spatial2DView(name="sparse input", origin=paths.SPARSE),
        rrb.Spatial2DView(name="prediction", origin=paths.PREDICTION),
        error,
    ], image_size, "images")
    # Back-projected depth images would bury the point cloud: the 3D view shows the cloud, the
    # camera with its image, the LiDAR / VO points and the trajectory.
    hidden = [paths.PREDICTION, paths.GROUND_TRUTH, paths.SPARSE_TO_DENSE, paths.COMPARE, paths.QUERY]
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


def _depth_tab(layout: Layout, image_size: tuple[int, int]) -> rrb.Container:
    views = [rrb.Spatial2DView(name="prediction", origin=paths.PREDICTION)]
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
                  rrb.Spatial2DView(name="prediction - compared (m)", origin=paths.DIFFERENCE)]
    return rrb.Grid(*views, grid_columns=2 if len(views) > 3 else 1, name="depth & errors")


def _stage_tab(stage: StageLayout, knockouts: bool) -> rrb.Container:
    """The stage's depth above a grid of its heads: one column per head in chain order, one row
    per map, so reading a row left to right shows each head refining the previous one."""
    kinds = [*HEAD_MAPS, KNOCKOUT] if knockouts else list(HEAD_MAPS)
    grid = rrb.Grid(
        *(rrb.Spatial2DView(name=f"head {head}: {_HEAD_MAP_TITLES[kind]}", origin=paths.head_path(stage.index, head, kind))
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
