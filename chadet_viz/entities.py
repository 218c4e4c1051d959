"""The entity paths of a recording: what it holds and where. The one place that decides them;
`logger.RecordingLogger` writes them, `blueprint` lays them out.

Every entity below is logged on the `frame` timeline unless marked static.

    world                                   view coordinates (static): the first frame's camera
    world/camera                            Transform3D (camera-to-world) + Pinhole (K)
    world/camera/rgb                        the image (JPEG)
    world/camera/query                      the attention query pixel (static)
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
    compare/difference                      prediction - compare (m)
    stages/stage_<k>/depth                  decoder stage k's depth at its own resolution
    attention/stage_<k>/head_<i>/max_weight     } per head, at the stage's feature resolution
    attention/stage_<k>/head_<i>/entropy        } (k = 0 is the coarsest, first decoder stage;
    attention/stage_<k>/head_<i>/query          }  i follows the head chain, so head i refines
    attention/stage_<k>/head_<i>/output         }  head i-1's output)
    attention/stage_<k>/head_<i>/knockout   `--knockouts`: depth change without this head (m)
    metrics/{mae,rmse,imae,irmse}           per frame (mm, 1/km); `.../compare` for `--compare`
    metrics/{rmse,mae}_boundary             per frame, RMSE and MAE (mm) on errors/boundaries' pixels
    metrics/{rmse,mae}_interior             per frame, on the other evaluated pixels
    diagnostics/{frame_ms,rss_mb,open_files}    the app's wall time per frame, resident memory
                                            and open file descriptors (a long run's health)
    diagnostics/skipped                     a warning at each frame that could not be read
    info                                    markdown (static): model, checkpoint, data, means
"""
from __future__ import annotations

TIMELINE = "frame"

WORLD = "world"
CAMERA = "world/camera"
RGB = "world/camera/rgb"
QUERY = "world/camera/query"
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
FRAME_MS = "diagnostics/frame_ms"
RSS_MB = "diagnostics/rss_mb"
OPEN_FILES = "diagnostics/open_files"
SKIPPED = "diagnostics/skipped"

#: What is logged per attention head, in display order.
HEAD_MAPS = ("max_weight", "entropy", "query", "output")
KNOCKOUT = "knockout"


def stage_depth_path(stage: int) -> str:
    return f"stages/stage_{stage}/depth"


def head_path(stage: int, head: int, kind: str) -> str:
    return f"attention/stage_{stage}/head_{head}/{kind}"


def metric_path(metric: str, compare: bool = False) -> str:
    return f"metrics/{metric.lower()}" + ("/compare" if compare else "")
