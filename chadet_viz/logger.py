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
from chadet_core.evaluation.metrics import METRIC_NAMES, METRIC_UNITS, REGION_METRIC_NAMES, eval_mask
from chadet_core.geometry.pointcloud import PointCloud
from chadet_core.inference.inspection import StageSummary
from chadet_core.inference.predictor import Prediction
from chadet_viz.diagnostics import ProcessSample
from chadet_viz.encoders import encoded_jpeg, encoded_png, png, pooled, to_uint16
from chadet_viz.entities import (
    ABS_ERROR,
    BOUNDARIES,
    BOUNDARY_ERROR,
    CAMERA,
    CHAIN_CUT,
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
    QUERIES,
    QUERY_WINDOWS,
    REFINEMENT_METRICS,
    REGIONS,
    REL_ERROR,
    RGB,
    RSS_MB,
    SKIPPED,
    SPARSE,
    SPARSE_TO_DENSE,
    SUMMARY,
    TIMELINE,
    TRAJECTORY,
    WORLD,
    WORST_FRAMES,
    band_path,
    effect_path,
    head_path,
    metric_path,
    refinement_path,
    stage_depth_path,
    zoom_path,
)
from chadet_viz.review import FrameReview, RunReview, summary_markdown

#: Ground-truth pixels whose depth ratio max(p/g, g/p) exceeds this are outliers (the usual
#: delta < 1.25 accuracy threshold, inverted).
OUTLIER_RATIO = 1.25
#: BGRA of pixels without ground truth (transparent), inliers and outliers.
_OUTLIER_COLORS = np.array([(0, 0, 0, 0), (110, 110, 110, 255), (40, 40, 255, 255)], dtype=np.uint8)
_METRIC_COLORS = {"primary": (31, 119, 180), "compare": (255, 127, 14)}
_REGION_COLORS = {"boundary": (214, 39, 40), "interior": (127, 127, 127)}
#: One colour per decoder stage, coarsest first, for the query windows.
_STAGE_COLORS = [(255, 80, 80), (255, 200, 0), (80, 220, 80), (0, 200, 255), (200, 120, 255)]
_ERROR_STEPS = 256
#: BGRA of boundary pixels in the overlay (magenta), the rest transparent.
_BOUNDARY_COLOR = (255, 0, 255, 255)
#: Per-head maps of more pixels than this are logged as block means (float16 at full resolution
#: would be 1.3 MB a frame for the finest stage of a KITTI frame alone).
HEAD_MAP_PIXELS = 8192
#: The same for knock-out and chain-cut maps, which are image-sized.
CHANGE_MAP_PIXELS = 32768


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
    #: Every decoder stage's stride, coarsest first (the per-stage series; CHADET only).
    stage_strides: tuple[int, ...] = ()

    @property
    def map(self) -> bool:
        """Whether each frame adds `map_points` of its cloud to `world/map`."""
        return self.map_points > 0

    @property
    def metrics(self) -> tuple[str, ...]:
        """The per-frame metrics plotted: the four, and where there is ground truth, RMSE and MAE at
        object boundaries and in the interior."""
        return (*METRIC_NAMES, *REGION_METRIC_NAMES) if self.ground_truth else METRIC_NAMES

    @property
    def boundary_source(self) -> str:
        """What the boundary overlay is made from (the views' titles say it)."""
        return "ground truth" if self.ground_truth else "the prediction's depth jumps (no ground truth)"


def pooling(size: tuple[int, int], max_pixels: int) -> int:
    """The block size (a power of 2) at which a (h, w) map is logged: 1 when it has at most
    `max_pixels` pixels."""
    h, w = size
    factor = 1
    while (h // factor) * (w // factor) > max_pixels and min(h, w) // factor > 1:
        factor *= 2
    return factor


@dataclass
class FrameResult:
    """Everything about one frame that the recording shows.

    Attributes:
        index: position on the `frame` timeline.
        pose: (4, 4) camera-to-world, world = first frame's camera.
        previous_centre: (3,) camera centre of the previous frame logged (None for the first):
            the trajectory's segment of this frame starts there.
        points: the cloud, or a future of it still being computed (resolved when it is logged).
        review: the frame's numbers (`review_frame`): metrics per model, boundaries, stages,
            heads, bands, the worst region; or a future of them (resolved by `log_frame`).
        frame_seconds: the app's wall time since the previous frame was logged.
        process: the app's memory and open files when the frame was logged.
    """

    index: int
    frame: Frame
    prediction: Prediction
    pose: np.ndarray
    review: FrameReview | Future
    previous_centre: np.ndarray | None = None
    points: PointCloud | Future | None = None
    compare: Prediction | None = None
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
        encoder: runs the image encodings of a frame (PNG / JPEG, which release the GIL) in
            parallel; None encodes in the calling thread, one after the other. Everything is logged from the calling
            thread, in a fixed order.
    """

    def __init__(self, rec: rr.RecordingStream, layout: Layout, eval_range: tuple[float, float],
                 ranges: DisplayRanges | None = None, encoder: Executor | None = None) -> None:
        self.rec = rec
        self.encoder = encoder or _InlineExecutor()
        self.layout = layout
        self.eval_range = eval_range
        self.ranges = ranges or DisplayRanges.for_domain(layout.domain)

    # ---------------------------------------------------------------------------------------
    # Static

    def log_setup(self, model_names: list[str]) -> None:
        """What never changes: world axes, series names and colours."""
        rec = self.rec
        rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
        roles = ["primary", "compare"][: len(model_names)]
        for name in self.layout.metrics:
            for role, model in zip(roles, model_names):
                label = f"{metric_title(name)} {model}"
                rec.log(metric_path(name, role == "compare"),
                        rr.SeriesLines(names=label, colors=_METRIC_COLORS[role], widths=2.0), static=True)
        if self.layout.ground_truth and self.layout.stage_strides:
            for metric in REFINEMENT_METRICS:
                for k, stage in enumerate(self.layout.stage_strides):
                    color = _STAGE_COLORS[k % len(_STAGE_COLORS)]
                    rec.log(refinement_path(metric, k),
                            rr.SeriesLines(names=f"stage {k} (stride {stage})", colors=color, widths=2.0), static=True)
                rec.log(refinement_path(metric, None),
                        rr.SeriesLines(names="output", colors=(255, 255, 255), widths=3.0), static=True)

    def log_review(self, run: RunReview) -> None:
        """The run's summary (markdown), and a marker at each of its worst frames on the timeline."""
        for rank, (index, value) in enumerate(run.worst_frames(), 1):
            self.rec.set_time(TIMELINE, sequence=index)
            self.rec.log(WORST_FRAMES, rr.TextLog(f"worst frame #{rank} by boundary RMSE: {value:.0f} mm",
                                                  level=rr.TextLogLevel.WARN))
        self.rec.log(SUMMARY, rr.TextDocument(summary_markdown(run), media_type=rr.MediaType.MARKDOWN), static=True)

    def log_skipped(self, index: int, reason: str) -> None:
        """A frame that could not be read or run: a warning on the timeline at its position."""
        self.rec.set_time(TIMELINE, sequence=index)
        self.rec.log(SKIPPED, rr.TextLog(f"frame {index} skipped: {reason}", level=rr.TextLogLevel.WARN))

    def log_info(self, info: RunInfo) -> None:
        self.rec.log(INFO, rr.TextDocument(_info_markdown(info), media_type=rr.MediaType.MARKDOWN), static=True)

    # ---------------------------------------------------------------------------------------
    # Per frame

    def log_frame(self, result: FrameResult) -> None:
        rec, frame, prediction, review = self.rec, result.frame, result.prediction, result.review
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
        if prediction.quasi_dense is not None and self.layout.sparse_to_dense:
            encode(SPARSE_TO_DENSE, self._depth, prediction.quasi_dense)
        if frame.gt_depth is not None:
            encode(GROUND_TRUTH, self._depth, frame.gt_depth)
        if result.compare is not None:
            encode(COMPARE, self._depth, result.compare.depth)
            encode(DIFFERENCE, _diverging, prediction.depth - result.compare.depth, self.ranges.difference, 1 << 30)
        self._encode_stages(encode, prediction)
        # The review may still be computed beside the encodings above: wait for it only now.
        if isinstance(review, Future):
            review = result.review = review.result()
        encode(BOUNDARIES, _overlay, review.boundaries.boundary)
        if frame.gt_depth is not None:
            evaluated = eval_mask(frame.gt_depth, *self.eval_range)
            self._encode_errors(encode, prediction.depth, frame.gt_depth, evaluated, review.boundaries.boundary)
        if review.zoom is not None:
            self._encode_zooms(encode, result)
        for path, image in images:
            rec.log(path, image.result())
        self._log_queries(prediction)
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
        for m, metrics in enumerate(review.metrics):
            self._log_metrics(metrics, compare=m > 0)
        self._log_review(review)
        self._log_diagnostics(result)

    def _log_queries(self, prediction: Prediction) -> None:
        """The query pixels on the RGB, and their attention window at every logged stage."""
        if not self.layout.stages or not prediction.query_pixels:
            return
        labels = [f"q{q}" for q in range(len(prediction.query_pixels))]
        self.rec.log(QUERIES, rr.Points2D(prediction.query_pixels, radii=rr.Radius.ui_points(5.0),
                                          colors=(0, 255, 255), labels=labels))
        boxes, colors, names = [], [], []
        for stage in self.layout.stages:
            summary = prediction.stages[stage.index]
            for q, (x0, y0, x1, y1) in enumerate(summary.query_windows):
                boxes.append((x0, y0, x1 - x0, y1 - y0))
                colors.append(_STAGE_COLORS[stage.index % len(_STAGE_COLORS)])
                names.append(f"q{q} s{stage.stride}")
        self.rec.log(QUERY_WINDOWS, rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYWH, colors=colors,
                                               labels=names, show_labels=False, radii=rr.Radius.ui_points(1.0)))

    def _log_review(self, review: FrameReview) -> None:
        """Per-stage series, head-effect bar charts and error by depth band."""
        rec = self.rec
        if review.stages:
            for metric in REFINEMENT_METRICS:
                for k, stage in enumerate(review.stages):
                    if metric in stage:
                        rec.log(refinement_path(metric, k), rr.Scalars(stage[metric]))
                if metric in review.metrics[0]:
                    rec.log(refinement_path(metric, None), rr.Scalars(review.metrics[0][metric]))
        for effect, effects in (("direct", review.direct), ("knockout", review.knockouts)):
            for stage in {e.stage for e in effects}:
                heads = [e for e in effects if e.stage == stage]
                for region, offset in zip(REGIONS, (-0.2, 0.2)):
                    rec.log(effect_path(stage, effect, region), _bars(
                        [e.change.get(region, 0.0) for e in heads], [e.head + offset for e in heads], 0.4,
                        _REGION_COLORS[region]))
        if review.chain_cut is not None:
            rec.log(CHAIN_CUT, _bars([review.chain_cut.change.get(r, 0.0) for r in REGIONS], [0, 1], 0.8,
                                     _REGION_COLORS["boundary"]))
        for m, bands in enumerate(review.bands):
            if not bands:
                continue
            left = m == 0
            for metric in ("RMSE", "MAE"):
                rec.log(band_path(metric, compare=not left), _bars(
                    [b.get(metric, 0.0) for b in bands],
                    [lo + (0.25 if left else 0.75) * (hi - lo) for lo, hi in (b["band"] for b in bands)],
                    [0.45 * (hi - lo) for lo, hi in (b["band"] for b in bands)],
                    _METRIC_COLORS["primary" if left else "compare"]))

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

    def _encode_zooms(self, encode: Callable[..., None], result: FrameResult) -> None:
        """Crops of the frame's worst boundary region: RGB, ground truth, each model's depth and
        absolute error (on the evaluated pixels, the error maps' colour range)."""
        frame = result.frame
        x0, y0, x1, y1 = result.review.zoom
        crop = (slice(y0, y1), slice(x0, x1))
        gt = frame.gt_depth[crop]
        evaluated = eval_mask(gt, *self.eval_range)
        encode(zoom_path("rgb"), encoded_jpeg, frame.rgb[crop][..., ::-1])
        encode(zoom_path("ground_truth"), self._depth, gt)
        models = [("prediction", "error", result.prediction)]
        if result.compare is not None:
            models.append(("compare", "compare_error", result.compare))
        for depth_kind, error_kind, prediction in models:
            depth = prediction.depth[crop]
            encode(zoom_path(depth_kind), self._depth, depth)
            encode(zoom_path(error_kind), self._error, np.where(evaluated, np.abs(depth - gt), 0.0), evaluated,
                   self.ranges.abs_error)

    def _encode_stages(self, encode: Callable[..., None], prediction: Prediction) -> None:
        """Each logged stage's depth, and per head its maps as float tensors (hovering shows the
        value): max weight and entropy in [0, 1], output norm, the query pixels' weights, and
        with `--knockouts` the signed knock-out change over a symmetric range."""
        for stage in self.layout.stages:
            summary = prediction.stages[stage.index]
            encode(stage_depth_path(stage.index), self._depth, _stage_resolution(summary))
            for i in stage.heads:
                head = summary.heads[i]
                encode(head_path(stage.index, i, "max_weight"), _tensor, head.max_weight, (0.0, 1.0), HEAD_MAP_PIXELS)
                encode(head_path(stage.index, i, "entropy"), _tensor, head.entropy, (0.0, 1.0), HEAD_MAP_PIXELS)
                encode(head_path(stage.index, i, "output"), _tensor, head.output_norm, None, HEAD_MAP_PIXELS)
                if head.query_weights.size:
                    # The query pixels' windows side by side, q0 first: (window, queries * window).
                    side_by_side = np.concatenate(list(head.query_weights), axis=1)
                    encode(head_path(stage.index, i, "query"), _tensor, side_by_side, (0.0, 1.0), HEAD_MAP_PIXELS)
                if self.layout.knockouts and (stage.index, i) in prediction.knockouts:
                    encode(head_path(stage.index, i, KNOCKOUT), _diverging, prediction.knockouts[(stage.index, i)],
                           self.ranges.knockout, CHANGE_MAP_PIXELS)
        if self.layout.knockouts and prediction.chain_cut is not None:
            encode(f"{CHAIN_CUT}/change", _diverging, prediction.chain_cut, self.ranges.knockout, CHANGE_MAP_PIXELS)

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


class _InlineExecutor(Executor):
    """Runs each submitted call at once, in the caller's thread."""

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # delivered by .result(), like a pool's future
            future.set_exception(exc)
        return future


def _tensor(values: np.ndarray, value_range: tuple[float, float] | None, max_pixels: int) -> rr.Tensor:
    """A float map as a float16 tensor (block means above `max_pixels`), over `value_range`
    (None: the map's own 0 to its 99th percentile, so that one hot pixel does not wash it out)."""
    factor = pooling(values.shape, max_pixels)
    data = pooled(values, factor).astype(np.float16)
    if value_range is None:
        value_range = (0.0, float(np.percentile(data, 99)) or 1.0)
    return rr.Tensor(data, dim_names=("height", "width"), value_range=value_range)


def _diverging(change: np.ndarray, full_scale: float, max_pixels: int) -> rr.Tensor:
    """A signed map (metres) as a float16 tensor over the symmetric [-full_scale, full_scale]."""
    return _tensor(change, (-full_scale, full_scale), max_pixels)


def _overlay(boundary: np.ndarray) -> rr.EncodedImage:
    """Boundary pixels in magenta, the rest transparent (BGRA PNG; a depth image's empty pixels
    would hide the RGB under it)."""
    image = np.zeros((*boundary.shape, 4), np.uint8)
    image[boundary] = _BOUNDARY_COLOR
    return encoded_png(image)


def _bars(values: list[float], positions: list[float], widths, color) -> rr.BarChart:
    return rr.BarChart(np.asarray(values, np.float64), abscissa=np.asarray(positions, np.float64),
                       widths=np.broadcast_to(np.asarray(widths, np.float32), (len(values),)).copy(), color=color)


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
              f"above {OUTLIER_RATIO}. Attention maps are float tensors (hover for the value): max "
              "weight (1 = one key), entropy over log(window^2) (1 = uniform), output norm, and the "
              f"query pixels' raw weights; maps above {HEAD_MAP_PIXELS} pixels are block means. "
              "Knock-outs and differences are metres over a symmetric range."]
    return "\n".join(lines)
