"""The entity paths of a recording: what it holds and where. The one place that decides them;
`logger.RecordingLogger` writes them, `blueprint` lays them out.

Every entity below is logged on the `frame` timeline unless marked static.

    world                                   view coordinates (static): the first frame's camera
    world/camera                            Transform3D (camera-to-world) + Pinhole (K)
    world/camera/rgb                        the image (JPEG)
    world/camera/boundaries                 object boundaries over the RGB (magenta; the view's
                                            title names their source: ground truth, or without
                                            it the prediction's own depth jumps)
    world/camera/queries                    the attention query pixels, q0 first
    world/camera/query_windows              each query's attention window at every stage
    world/camera/sparse                     the sparse input      } depth images, uint16 PNG in
    world/camera/sparse_to_dense            CHADET's quasi-dense  } 1/256 m, one fixed colormap
    world/camera/prediction                 predicted depth       } range; under the Pinhole the
    world/camera/ground_truth               when the data has it  } viewer back-projects them
    world/camera/compare                    `--compare`: the second model's depth
    world/points                            coloured points of the prediction (world frame)
    world/map                               with a map: a thinned copy of each frame's points,
                                            shown for every frame up to the cursor (the 3D
                                            view's visible time range), so the drive builds up
    world/trajectory                        the camera's step from the previous frame, shown
                                            for every frame up to the cursor: each frame logs
                                            one segment, not the whole path again
    errors/{abs,rel}                        |pred - gt| (m) and |pred - gt| / gt on evaluated pixels
    errors/outliers                         red: outlier (max(p/g, g/p) > 1.25), grey: inlier
    errors/boundaries                       |pred - gt| (m) at object boundaries only: evaluated
                                            pixels within a pixel of a ground-truth depth jump
                                            of more than 10 % (`depth_edge_mask`)
    compare/difference                      prediction - compare (m), float tensor, symmetric range
    zoom/{rgb,ground_truth,prediction,error}    crops of the frame's worst boundary region (the
    zoom/{compare,compare_error}                primary model's largest squared boundary error)
    stages/stage_<k>/depth                  decoder stage k's depth at its own resolution
    attention/stage_<k>/head_<i>/max_weight     } per head, float tensors at the stage's feature
    attention/stage_<k>/head_<i>/entropy        } resolution (block means above HEAD_MAP_PIXELS);
    attention/stage_<k>/head_<i>/output         } k = 0 is the coarsest stage; i follows the
    attention/stage_<k>/head_<i>/query          } chain. query: (query, row, col) weights over
                                                }  each query pixel's window
    attention/stage_<k>/head_<i>/knockout   `--knockouts`: depth change without this head (m)
    refinement/<metric>/stage_<k>           per frame, each stage's own depth map scored
    refinement/<metric>/output                (metric: rmse_boundary, ...), coarse to fine
    refinement/stage_<k>/{direct,knockout}/{boundary,interior}    bar charts over the stage's
                                            heads: mean |depth change| (mm) without the head,
                                            direct (no forward) or knocked out (`--knockouts`)
    refinement/chain_cut                    `--knockouts`: bars boundary, interior (mm)
    bands/{rmse,mae}[/compare]              error by ground-truth depth band (mm), bar charts
    metrics/{mae,rmse,imae,irmse}           per frame (mm, 1/km); `.../compare` for `--compare`
    metrics/{rmse,mae}_boundary             per frame, RMSE and MAE (mm) on errors/boundaries' pixels
    metrics/{rmse,mae}_interior             per frame, on the other evaluated pixels
    review/worst_frames                     a marker at each of the ten worst frames by boundary RMSE
    diagnostics/{frame_ms,rss_mb,open_files}    the app's wall time per frame, resident memory
                                            and open file descriptors (a long run's health)
    diagnostics/skipped                     a warning at each frame that could not be read
    info                                    markdown (static): model, checkpoint, data, means
    summary                                 markdown (static): the run's boundary / interior
                                            tables per model, stage and head, bands, worst frames
"""
from __future__ import annotations

TIMELINE = "frame"

WORLD = "world"
CAMERA = "world/camera"
RGB = "world/camera/rgb"
BOUNDARIES = "world/camera/boundaries"
QUERIES = "world/camera/queries"
QUERY_WINDOWS = "world/camera/query_windows"
SPARSE = "world/camera/sparse"
SPARSE_TO_DENSE = "world/camera/sparse_to_dense"
PREDICTION = "world/camera/prediction"
GROUND_TRUTH = "world/camera/ground_truth"
COMPARE = "world/camera/compare"
POINTS = "world/points"
MAP = "world/map"
TRAJECTORY = "world/trajectory"
ABS_ERROR = "errors/abs"
REL_ERROR = "errors/rel"
OUTLIERS = "errors/outliers"
BOUNDARY_ERROR = "errors/boundaries"
DIFFERENCE = "compare/difference"
INFO = "info"
SUMMARY = "summary"
WORST_FRAMES = "review/worst_frames"
CHAIN_CUT = "refinement/chain_cut"
FRAME_MS = "diagnostics/frame_ms"
RSS_MB = "diagnostics/rss_mb"
OPEN_FILES = "diagnostics/open_files"
SKIPPED = "diagnostics/skipped"

#: What is logged per attention head, in display order.
HEAD_MAPS = ("max_weight", "entropy", "output", "query")
KNOCKOUT = "knockout"
#: Crops of the worst boundary region; the compare ones with `--compare`.
ZOOMS = ("rgb", "ground_truth", "prediction", "error", "compare", "compare_error")
#: The per-stage series (`refinement_path`), as metric names of the evaluator.
REFINEMENT_METRICS = ("RMSE_boundary", "RMSE_interior", "MAE_boundary", "MAE_interior")
#: Head effects: "direct" (from the trace, always) and "knockout" (`--knockouts`).
EFFECTS = ("direct", "knockout")
REGIONS = ("boundary", "interior")


def stage_depth_path(stage: int) -> str:
    return f"stages/stage_{stage}/depth"


def head_path(stage: int, head: int, kind: str) -> str:
    return f"attention/stage_{stage}/head_{head}/{kind}"


def metric_path(metric: str, compare: bool = False) -> str:
    return f"metrics/{metric.lower()}" + ("/compare" if compare else "")


def zoom_path(kind: str) -> str:
    return f"zoom/{kind}"


def refinement_path(metric: str, stage: int | None) -> str:
    """A stage's series of `metric`; stage None = the network's output."""
    return f"refinement/{metric.lower()}/" + ("output" if stage is None else f"stage_{stage}")


def effect_path(stage: int, effect: str, region: str) -> str:
    return f"refinement/stage_{stage}/{effect}/{region}"


def band_path(metric: str, compare: bool = False) -> str:
    return f"bands/{metric.lower()}" + ("/compare" if compare else "")
