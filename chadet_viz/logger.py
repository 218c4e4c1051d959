"""Writes frames into a recording at the paths `entities` lists (the layout is documented there)."""
from __future__ import annotations

from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
import rerun as rr

from chadet_core.data.frame import Frame
from chadet_core.errors import UserInputError
from chadet_core.evaluation.metrics import METRIC_NAMES, METRIC_UNITS, REGION_METRIC_NAMES, depth_edge_mask, eval_mask
from chadet_core.geometry.pointcloud import PointCloud
from chadet_core.inference.inspection import StageSummary
from chadet_core.inference.predictor import Prediction
from chadet_viz.diagnostics import ProcessSample
from chadet_viz.encoders import colormapped, diverging_lut, encoded_jpeg, encoded_png, jpeg, png, to_uint16
from chadet_viz.entities import (
    ABS_ERROR,
    BOUNDARY_ERROR,
    CAMERA,
    COMPARE,
    DIFFERENCE,
    FRAME_MS,
    GROUND_TRUTH,
    HEAD_MAPS,
    INFO,
    KNOCKOUT,
    MAP,
    OPEN_FILES,
    OUTLIERS,
    POINTS,
    PREDICTION,
    QUERY,
    REL_ERROR,
    RGB,
    RSS_MB,
    SKIPPED,
    SPARSE,
    SPARSE_TO_DENSE,
    TIMELINE,
    TRAJECTORY,
    WORLD,
    head_path,
    metric_path,
    stage_depth_path,
)

#: Ground-truth pixels whose depth ratio max(p/g, g/p) exceeds this are outliers (the usual
#: delta < 1.25 accuracy threshold, inverted).
OUTLIER_RATIO = 1.25
#: BGRA of pixels without ground truth (transparent), inliers and outliers.
_OUTLIER_COLORS = np.array([(0, 0, 0, 0), (110, 110, 110, 255), (40, 40, 255, 255)], dtype=np.uint8)
_METRIC_COLORS = {"primary": (31, 119, 180), "compare": (255, 127, 14)}
_ERROR_STEPS = 256


def metric_title(name: str) -> str:
    """A per-frame metric's name with its unit, as plots and series show it."""
    if name in REGION_METRIC_NAMES:
        metric, region = name.split("_")
        return f"{region} {metric} (mm)"
    return f"{name} ({METRIC_UNITS[name]})"


@dataclass(frozen=True)
class DisplayRanges:
    """Fixed colormap ranges (metres unless noted), so that frames compare at a glance."""

    depth: float
    abs_error: float
    difference: float
    knockout: float
    rel_error: float = 0.2                  # fraction of the true depth
    frustum: float = 1.0                    # drawn size of the camera in 3D

    @classmethod
    def for_domain(cls, domain: str) -> "DisplayRanges":
        if domain == "street":
            return cls(depth=80.0, abs_error=5.0, difference=5.0, knockout=1.0, frustum=2.0)
        if domain == "room":
            return cls(depth=8.0, abs_error=0.5, difference=0.5, knockout=0.1, frustum=0.3)
        raise UserInputError(f"domain must be 'street' or 'room', got {domain!r}")


@dataclass(frozen=True)
class StageLayout:
    """One decoder stage as logged: index k (0 = coarsest), stride, window and logged heads."""

    index: int
    stride: int
    window: int
    heads: tuple[int, ...]


@dataclass(frozen=True)
class Layout:
    """What the recording contains; the blueprint is built from it before the first frame."""

    domain: str
    stages: tuple[StageLayout, ...] = ()
    ground_truth: bool = False
    sparse_to_dense: bool = False
    compare: bool = False
    knockouts: bool = False
    map_points: int = 0

    @property
    def map(self) -> bool:
        """Whether each frame adds `map_points` of its cloud to `world/map`."""
        return self.map_points > 0

    @property
    def metrics(self) -> tuple[str, ...]:
        """The per-frame metrics plotted: the four, and where there is ground truth, RMSE and MAE at
        object boundaries and in the interior."""
        return (*METRIC_NAMES, *REGION_METRIC_NAMES) if self.ground_truth else METRIC_NAMES


@dataclass
class FrameResult:
    """Everything about one frame that the recording shows.

    Attributes:
        index: position on the `frame` timeline.
        pose: (4, 4) camera-to-world, world = first frame's camera.
        previous_centre: (3,) camera centre of the previous frame logged (None for the first):
            the trajectory's segment of this frame starts there.
        points: the cloud, or a future of it still being computed (resolved when it is logged).
        metrics: the evaluator's metrics of `prediction` (None without ground truth in range).
        frame_seconds: the app's wall time since the previous frame was logged.
        process: the app's memory and open files when the frame was logged.
    """

    index: int
    frame: Frame
    prediction: Prediction
    pose: np.ndarray
    previous_centre: np.ndarray | None = None
    points: PointCloud | Future | None = None
    metrics: dict[str, float] | None = None
    compare: Prediction | None = None
    compare_metrics: dict[str, float] | None = None
    frame_seconds: float | None = None
    process: ProcessSample | None = None


@dataclass
class RunInfo:
    """The text panel: what ran on what, and (at the end) the mean metrics per model."""

    models: list[str]
    checkpoints: list[str]
    dataset: str
    sequence: str
    frames: str
    pose_note: str
    means: dict[str, dict[str, float]] = field(default_factory=dict)
    frames_done: int = 0
    interrupted: bool = False


class RecordingLogger:
    """Logs frames into a `RecordingStream` following the layout above.

    Args:
        eval_range: (min, max) metres of the evaluation mask, so the error maps show exactly
            the pixels the metrics are computed on.
        query_pixel: (u, v) whose attention weights are logged.
        encoder: runs the image encodings of a frame (PNG / JPEG, which release the GIL) in
            parallel; None encodes in the calling thread, one after the other. Everything is logged from the calling
            thread, in a fixed order.
    """

    def __init__(self, rec: rr.RecordingStream, layout: Layout, eval_range: tuple[float, float],
                 query_pixel: tuple[int, int] | None = None, ranges: DisplayRanges | None = None,
                 encoder: Executor | None = None) -> None:
        self.rec = rec
        self.encoder = encoder or _InlineExecutor()
        self.layout = layout
        self.eval_range = eval_range
        self.query_pixel = query_pixel
        self.ranges = ranges or DisplayRanges.for_domain(layout.domain)
        self._diverging = diverging_lut()

    # ---------------------------------------------------------------------------------------
    # Static

    def log_setup(self, model_names: list[str]) -> None:
        """What never changes: world axes, series names, the query pixel."""
        rec = self.rec
        rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
        roles = ["primary", "compare"][: len(model_names)]
        for name in self.layout.metrics:
            for role, model in zip(roles, model_names):
                label = f"{metric_title(name)} {model}"
                rec.log(metric_path(name, role == "compare"),
                        rr.SeriesLines(names=label, colors=_METRIC_COLORS[role], widths=2.0), static=True)
        if self.query_pixel is not None and self.layout.stages:
            rec.log(QUERY, rr.Points2D([self.query_pixel], radii=rr.Radius.ui_points(6.0),
                                       colors=(255, 255, 0), labels="query"), static=True)

    def log_skipped(self, index: int, reason: str) -> None:
        """A frame that could not be read or run: a warning on the timeline at its position."""
        self.rec.set_time(TIMELINE, sequence=index)
        self.rec.log(SKIPPED, rr.TextLog(f"frame {index} skipped: {reason}", level=rr.TextLogLevel.WARN))

    def log_info(self, info: RunInfo) -> None:
        self.rec.log(INFO, rr.TextDocument(_info_markdown(info), media_type=rr.MediaType.MARKDOWN), static=True)

    # ---------------------------------------------------------------------------------------
    # Per frame

    def log_frame(self, result: FrameResult) -> None:
        rec, frame, prediction = self.rec, result.frame, result.prediction
        rec.set_time(TIMELINE, sequence=result.index)
        h, w = frame.size
        rec.log(CAMERA,
                rr.Transform3D(translation=result.pose[:3, 3], mat3x3=result.pose[:3, :3]),
                rr.Pinhole(image_from_camera=frame.K, resolution=[w, h], image_plane_distance=self.ranges.frustum))
        images: list[tuple[str, Future]] = []

        def encode(path: str, make: Callable, *args) -> None:
            """Start `make(*args)` in the encoder; its result is logged at `path` below, in order."""
            images.append((path, self.encoder.submit(make, *args)))

        encode(RGB, encoded_jpeg, frame.rgb[..., ::-1])
        encode(SPARSE, self._depth, frame.sparse_depth)
        encode(PREDICTION, self._depth, prediction.depth)
        if prediction.quasi_dense is not None:
            encode(SPARSE_TO_DENSE, self._depth, prediction.quasi_dense)
        if frame.gt_depth is not None:
            encode(GROUND_TRUTH, self._depth, frame.gt_depth)
            evaluated = eval_mask(frame.gt_depth, *self.eval_range)
            boundary = evaluated & depth_edge_mask(frame.gt_depth)
            self._encode_errors(encode, prediction.depth, frame.gt_depth, evaluated, boundary)
        if result.compare is not None:
            encode(COMPARE, self._depth, result.compare.depth)
            encode(DIFFERENCE, self._signed, prediction.depth - result.compare.depth, self.ranges.difference)
        self._encode_stages(encode, prediction)
        for path, image in images:
            rec.log(path, image.result())
        points = result.points.result() if isinstance(result.points, Future) else result.points
        if points is not None:
            radius = points.voxel_size / 2 if points.voxel_size else rr.Radius.ui_points(1.5)
            rec.log(POINTS, rr.Points3D(points.positions, colors=points.colors, radii=radius))
            if self.layout.map:
                thinned = points.evenly_thinned(self.layout.map_points)
                rec.log(MAP, rr.Points3D(thinned.positions, colors=thinned.colors, radii=rr.Radius.ui_points(1.0)))
        centre = result.pose[:3, 3]
        start = centre if result.previous_centre is None else result.previous_centre
        rec.log(TRAJECTORY, rr.LineStrips3D([[start, centre]], radii=rr.Radius.ui_points(2.0), colors=(255, 200, 0)))
        self._log_metrics(result.metrics, compare=False)
        self._log_metrics(result.compare_metrics, compare=True)
        self._log_diagnostics(result)

    def _log_diagnostics(self, result: FrameResult) -> None:
        if result.frame_seconds is not None:
            self.rec.log(FRAME_MS, rr.Scalars(1000.0 * result.frame_seconds))
        if result.process is not None:
            self.rec.log(RSS_MB, rr.Scalars(result.process.rss_mb))
            if result.process.open_files is not None:
                self.rec.log(OPEN_FILES, rr.Scalars(result.process.open_files))

    def _log_metrics(self, metrics: dict[str, float] | None, compare: bool) -> None:
        for name, value in (metrics or {}).items():
            self.rec.log(metric_path(name, compare), rr.Scalars(value))

    def _encode_errors(self, encode: Callable[..., None], depth: np.ndarray, gt: np.ndarray, mask: np.ndarray,
                       boundary: np.ndarray) -> None:
        """The error maps over the evaluated pixels `mask`, and at the object boundaries among them."""
        abs_error = np.where(mask, np.abs(depth - gt), 0.0)
        rel_error = np.divide(abs_error, gt, out=np.zeros_like(abs_error), where=mask)
        encode(ABS_ERROR, self._error, abs_error, mask, self.ranges.abs_error)
        encode(REL_ERROR, self._error, rel_error, mask, self.ranges.rel_error)
        ratio = np.maximum(depth, 1e-6) / np.where(mask, gt, 1.0)
        outlier = mask & ((ratio > OUTLIER_RATIO) | (ratio < 1.0 / OUTLIER_RATIO))
        # A 3-colour PNG is ~20x smaller than the raw class image a SegmentationImage would store.
        classes = mask.astype(np.uint8) + outlier.astype(np.uint8)
        encode(OUTLIERS, encoded_png, _OUTLIER_COLORS[classes])
        encode(BOUNDARY_ERROR, self._error, np.where(boundary, abs_error, 0.0), boundary, self.ranges.abs_error)

    def _encode_stages(self, encode: Callable[..., None], prediction: Prediction) -> None:
        summaries = prediction.stages
        for stage in self.layout.stages:
            summary = summaries[stage.index]
            encode(stage_depth_path(stage.index), self._depth, _stage_resolution(summary))
            heads = [summary.heads[i] for i in stage.heads]
            # Output norms are scaled per stage, so a stage's heads compare with one another.
            output_scale = max(float(np.percentile(h.output_norm, 99)) for h in heads) or 1.0
            uniform = 1.0 / stage.window**2
            for i, head in zip(stage.heads, heads):
                maps = {
                    # 0 = the query looks at all keys alike, 1 = at one key only.
                    "max_weight": (head.max_weight - uniform) / (1.0 - uniform),
                    "entropy": head.entropy,
                    "output": head.output_norm / output_scale,
                }
                if head.query_weights is not None:
                    # Raw weights (~1 / window^2) would render black: show them relative to the peak.
                    maps["query"] = head.query_weights / (head.query_weights.max() or 1.0)
                for kind in HEAD_MAPS:
                    if kind in maps:
                        encode(head_path(stage.index, i, kind), colormapped, maps[kind])
                if self.layout.knockouts and (stage.index, i) in prediction.knockouts:
                    delta = prediction.knockouts[(stage.index, i)]
                    encode(head_path(stage.index, i, KNOCKOUT), self._signed, delta, self.ranges.knockout)

    # ---------------------------------------------------------------------------------------
    # Encodings

    def _depth(self, depth: np.ndarray) -> rr.EncodedDepthImage:
        """uint16 PNG in 1/256 m (KITTI's format; 0 = no depth), turbo over a fixed range."""
        return rr.EncodedDepthImage(blob=png(to_uint16(depth, 256.0)), media_type="image/png", meter=256.0,
                                    colormap=rr.components.Colormap.Turbo,
                                    depth_range=(0.0, self.ranges.depth * 256.0))

    def _error(self, error: np.ndarray, mask: np.ndarray, full_scale: float) -> rr.EncodedDepthImage:
        """An error map in steps of `full_scale` / 256 (finer steps would not show against the
        fixed colour range, and cost PNG bytes); pixels without ground truth are 0, i.e. empty.

        uint16, although 8 bits would be enough: the viewer (0.41) draws 8-bit depth PNGs black.
        """
        levels = to_uint16(error, _ERROR_STEPS / full_scale)
        levels[mask & (levels == 0)] = 1
        return rr.EncodedDepthImage(blob=png(levels), media_type="image/png", meter=_ERROR_STEPS / full_scale,
                                    colormap=rr.components.Colormap.Inferno, depth_range=(0.0, float(_ERROR_STEPS)))

    def _signed(self, delta: np.ndarray, full_scale: float) -> rr.EncodedImage:
        """Blue (negative) - white - red (positive) over [-full_scale, full_scale] metres."""
        levels = np.clip((delta / full_scale + 1.0) * 127.5, 0, 255).astype(np.uint8)
        return rr.EncodedImage(contents=jpeg(cv2.applyColorMap(levels, self._diverging)), media_type="image/jpeg")


class _InlineExecutor(Executor):
    """Runs each submitted call at once, in the caller's thread."""

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # delivered by .result(), like a pool's future
            future.set_exception(exc)
        return future


def _stage_resolution(summary: StageSummary) -> np.ndarray:
    """A stage's depth at its feature resolution (`inspect` upsamples it to the input)."""
    h, w = summary.heads[0].max_weight.shape
    return cv2.resize(summary.depth, (w, h), interpolation=cv2.INTER_AREA)


def _info_markdown(info: RunInfo) -> str:
    lines = [f"## {info.dataset} / {info.sequence}", "",
             "| | |", "|---|---|"]
    for i, (model, ckpt) in enumerate(zip(info.models, info.checkpoints)):
        lines.append(f"| {'model' if i == 0 else 'compared with'} | {model} (`{ckpt}`) |")
    lines += [f"| frames | {info.frames} |", f"| camera poses | {info.pose_note} |"]
    if info.frames_done:
        status = " (interrupted)" if info.interrupted else ""
        lines.append(f"| frames logged | {info.frames_done}{status} |")
    if info.means:
        lines += ["", "### Mean metrics", "",
                  "| model | " + " | ".join(f"{n} ({METRIC_UNITS[n]})" for n in METRIC_NAMES) + " |",
                  "|---" * (len(METRIC_NAMES) + 1) + "|"]
        for model, means in info.means.items():
            lines.append(f"| {model} | " + " | ".join(f"{means[n]:.1f}" for n in METRIC_NAMES) + " |")
    lines += ["", "Errors: `errors/abs` in metres, `errors/rel` as a fraction of the true depth "
              "(both read as 'depth' on hover), fixed colour ranges; outliers have a depth ratio "
              f"above {OUTLIER_RATIO}. Attention maps are normalised for display: max weight 0 = "
              "uniform, 1 = one key; entropy 1 = uniform; query weights relative to their peak; "
              "head outputs relative to the stage's largest."]
    return "\n".join(lines)
