"""reader -> model(s) -> results -> logger, frame by frame, with a progress bar and metrics."""
from __future__ import annotations

import os
import queue
import threading
import time
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, Task, TextColumn, TimeElapsedColumn
from rich.text import Text

from chadet_core.data.base import Reader, parse_frame_range
from chadet_core.data.frame import Frame
from chadet_core.errors import ChadetError, DataError, UserInputError
from chadet_core.evaluation.metrics import MetricAccumulator, eval_range
from chadet_core.geometry.pointcloud import point_cloud
from chadet_core.inference.poses import CameraTrajectory
from chadet_core.inference.predictor import Prediction, Predictor
from chadet_core.model import Chadet, PoseNet
from chadet_viz.blueprint import build_blueprint
from chadet_viz.diagnostics import sample_process
from chadet_viz.logger import DisplayRanges, FrameResult, Layout, RecordingLogger, RunInfo, StageLayout
from chadet_viz.recording import GRPC_PORT, WEB_PORT, Output, Recording, interrupts_deferred, web_viewer_url
from chadet_viz.review import RunReview, choose_query_pixels, review_frame
from chadet_viz.rrd_files import left_behind_notice

_POSE_NOTES = {
    "dataset": "from the dataset (world = first frame's camera)",
    "pose network": "chained from the pose network's frame-to-frame motion (world = first frame's camera)",
    "none": "unknown: no poses in the data and no pose network shipped, so every camera sits at "
            "the origin and the frames' point clouds overlap",
}


@dataclass(frozen=True)
class LoadedModel:
    """A model ready to run, its display name and where it came from (path or baseline)."""

    model: torch.nn.Module
    name: str
    source: str


@dataclass(frozen=True)
class PipelineOptions:
    """What to run and log (the command line's shared options).

    Attributes:
        frames: `start:stop:step` within the sequence, None = all.
        stages, heads: decoder stages (0 = coarsest) and heads whose attention is logged;
            None = all, () = none (and the model runs without inspection, faster).
        knockouts: also log each head's knock-out depth change and the chain cut's (one extra
            forward per head, and one).
        query_pixels: (u, v) whose attention weights are logged; None = each frame's worst
            boundary pixels (`choose_query_pixels`).
        ply_dir: also write each frame's point cloud there as `<frame>.ply`.
        strict: stop at the first frame that cannot be read (the frames done are kept); by
            default such a frame is skipped, reported and the run goes on.
        map: accumulate the frames' clouds in world coordinates (`world/map`); None = when the
            data has camera poses (without them every camera sits at the origin).
        map_points: points each frame adds to the map.
    """

    frames: str | None = None
    max_points: int = 40_000
    stages: tuple[int, ...] | None = None
    heads: tuple[int, ...] | None = None
    knockouts: bool = False
    query_pixels: tuple[tuple[int, int], ...] | None = None
    device: str = "cpu"
    ply_dir: Path | None = None
    strict: bool = False
    map: bool | None = None
    map_points: int = 4000


@dataclass
class Timings:
    """Seconds spent per part of the pipeline, summed over frames."""

    read: float = 0.0
    infer: float = 0.0
    knockouts: float = 0.0      # inside infer: the knock-out and chain-cut forwards
    points: float = 0.0
    log: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {"read": self.read, "infer": self.infer, "knockouts": self.knockouts, "points": self.points,
                "log": self.log}


@dataclass
class RunSummary:
    """How a run went: frames logged, whether Ctrl-C stopped it, timings and mean metrics."""

    frames: int
    interrupted: bool
    wall_s: float
    timings: Timings
    means: dict[str, dict[str, float]] = field(default_factory=dict)
    skipped: dict[str, list[str]] = field(default_factory=dict)
    recording: Recording | None = None     # closed; with --serve its web viewer still runs
    bad_frames: list[tuple[int, str]] = field(default_factory=list)
    stopped_at_bad_frame: bool = False
    review: RunReview | None = None


class _Prefetcher:
    """Reads (decodes, renders) the next frames in a thread while the model runs; a reader's
    exception is raised by `next` for the frame that failed. After a bad frame (ChadetError)
    reading goes on; any other exception ends it."""

    def __init__(self, view: Reader, first: Frame, timings: Timings, depth: int = 2) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._queue.put((first, None))
        self._stop = threading.Event()
        self._timings = timings
        self._thread = threading.Thread(target=self._read, args=(view,), name="prefetch", daemon=True)
        self._thread.start()

    def _read(self, view: Reader) -> None:
        for k in range(1, len(view)):
            tick = time.perf_counter()
            try:
                item = (view[k], None)
            except BaseException as exc:  # handed to the main thread, which decides
                item = (None, exc)
            self._timings.read += time.perf_counter() - tick
            while not self._stop.is_set():
                try:
                    self._queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if (item[1] is not None and not isinstance(item[1], ChadetError)) or self._stop.is_set():
                return

    def next(self) -> Frame:
        frame, error = self._queue.get()
        if error is not None:
            raise error
        return frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


class _LogWorker:
    """Points, metrics and logging of each inferred frame, in a thread so that Ctrl-C (which
    reaches the main thread) never stops a frame half-logged; an exception in the worker is
    raised by the next `submit` or by `close`.

    `submit` waits until the frame is logged. Overlapping logging with the next inference was
    slower on 2 cores (1.76 vs about 2 frames/s): OpenMP's threads and the encoders then fight
    for the cores and the GIL, while one after the other each gets both cores (the point cloud
    and the image encodings run in parallel in `pool`)."""

    def __init__(self, logger: RecordingLogger, accumulators: list[MetricAccumulator], review: RunReview,
                 options: PipelineOptions, ranges: DisplayRanges, overwrite: bool, timings: Timings,
                 on_frame: Callable[[], None], pool: Executor) -> None:
        self.logger, self.accumulators, self.review, self.options = logger, accumulators, review, options
        self.ranges, self.overwrite, self.timings, self.on_frame = ranges, overwrite, timings, on_frame
        self.pool = pool
        self.done = 0
        self._last_logged = time.perf_counter()
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="log", daemon=True)
        self._thread.start()

    def submit(self, position: int, frame: Frame, predictions: list[Prediction], pose: np.ndarray,
               previous_centre: np.ndarray | None) -> None:
        self._raise_if_failed()
        self._queue.put((position, frame, predictions, pose, previous_centre))
        self._queue.join()
        self._raise_if_failed()

    def close(self) -> None:
        """Log what was submitted, then stop."""
        self._queue.put(None)
        self._thread.join()
        self._raise_if_failed()

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._log(*item)
                except BaseException as exc:  # re-raised in the main thread
                    self._error = exc
            self._queue.task_done()

    def _log(self, position: int, frame: Frame, predictions: list[Prediction], pose: np.ndarray,
             previous_centre: np.ndarray | None) -> None:
        tick = time.perf_counter()
        cloud = self.pool.submit(self._point_cloud, position, frame, predictions[0], pose)
        # The review's numpy work runs beside the image encodings (both release the GIL).
        review = self.pool.submit(review_frame, position, frame, predictions, self.accumulators, self.review.dataset)
        compare = predictions[1] if len(predictions) > 1 else None
        result = FrameResult(index=position, frame=frame, prediction=predictions[0], pose=pose, review=review,
                             previous_centre=previous_centre, points=cloud, compare=compare,
                             frame_seconds=tick - self._last_logged, process=sample_process())
        self.logger.log_frame(result)
        self.review.add(result.review)
        self._last_logged = time.perf_counter()
        self.timings.log += self._last_logged - tick
        self.done += 1
        self.on_frame()

    def _point_cloud(self, position: int, frame: Frame, prediction: Prediction, pose: np.ndarray):
        tick = time.perf_counter()
        cloud = point_cloud(prediction.depth, frame.rgb, frame.K, pose, self.options.max_points, self.ranges.depth)
        if self.options.ply_dir is not None:
            cloud.save_ply(self.options.ply_dir / f"{position:06d}.ply", overwrite=self.overwrite)
        self.timings.points += time.perf_counter() - tick
        return cloud


class _FramesPerSecond(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{task.speed:.2f} frames/s" if task.speed else "-- frames/s", style="cyan")


def select_frames(reader: Reader, frames: str | None) -> tuple[Reader, range]:
    """The frames to run and their positions in the sequence (the `frame` timeline)."""
    if frames is None:
        return reader, range(len(reader))
    window = parse_frame_range(frames)
    view = reader.select(window)
    start, step = window.start or 0, window.step or 1
    return view, range(start, start + step * len(view), step)


def make_layout(model: torch.nn.Module, options: PipelineOptions, domain: str, ground_truth: bool, compare: bool,
                posed: bool = False) -> Layout:
    """Which stages and heads are logged, checked against the model's decoder; `posed`: the
    cameras can be placed, by the data's poses or a pose network (the map's default)."""
    map_points = options.map_points if (posed if options.map is None else options.map) else 0
    if not isinstance(model, Chadet):
        return Layout(domain, ground_truth=ground_truth, compare=compare, map_points=map_points)
    decoder = model.config.decoder_stages
    strides = tuple(spec.stride for spec in decoder)
    stages = tuple(range(len(decoder))) if options.stages is None else options.stages
    bad = [s for s in stages if not 0 <= s < len(decoder)]
    if bad:
        raise UserInputError(f"--stages {bad[0]}: the model's decoder has stages 0..{len(decoder) - 1} (0 = coarsest)")
    most = max(spec.heads for spec in decoder)
    if options.heads is not None:
        bad = [h for h in options.heads if not 0 <= h < most]
        if bad:
            raise UserInputError(f"--heads {bad[0]}: the model's stages have at most {most} heads (0..{most - 1})")
    layout_stages = []
    for s in stages:
        spec = decoder[s]
        chosen = tuple(h for h in range(spec.heads) if options.heads is None or h in options.heads)
        if chosen:
            layout_stages.append(StageLayout(s, spec.stride, spec.window, chosen))
    return Layout(domain, tuple(layout_stages), ground_truth=ground_truth, sparse_to_dense=bool(layout_stages),
                  compare=compare, knockouts=options.knockouts and bool(layout_stages), map_points=map_points,
                  stage_strides=strides)


def run_pipeline(
    reader: Reader,
    models: list[LoadedModel],
    metric_dataset: str,
    domain: str,
    output: Output,
    options: PipelineOptions = PipelineOptions(),
    pose_net: PoseNet | None = None,
    console: Console | None = None,
) -> RunSummary:
    """Run `models[0]` (and `models[1]`, the comparison, if given) over the reader's frames
    into a recording; Ctrl-C stops after the current frame and keeps what was logged.

    Args:
        metric_dataset: which evaluation range the metrics use (see `chadet_core.evaluation.metrics`).
        domain: 'street' or 'room' (display ranges).
        pose_net: chains camera poses for frames that have none.
    """
    console = console or Console(stderr=True)
    view, positions = select_frames(reader, options.frames)
    if len(view) == 0:
        raise DataError(f"{reader.name}: no frames to run")
    primary, *rest = models
    compare = rest[0] if rest else None
    started = time.perf_counter()
    timings = Timings()
    first = view[0]
    timings.read += time.perf_counter() - started
    layout = make_layout(primary.model, options, domain, first.gt_depth is not None, compare is not None,
                         posed=first.pose is not None or pose_net is not None)
    h, w = first.size
    for u, v in options.query_pixels or ():
        if not (0 <= u < w and 0 <= v < h):
            raise UserInputError(f"--query-pixel {u},{v} is outside the {w}x{h} image")
    queries = options.query_pixels or choose_query_pixels(eval_range(metric_dataset))
    # Inspection also gives the per-stage series and the heads' direct contributions: it runs
    # whenever the model is CHADET, and `--stages none` only leaves the attention maps out.
    predictors = [Predictor(primary.model, primary.name, options.device, inspect=True,
                            knockouts=layout.knockouts, query_pixels=queries)]
    if compare is not None:
        predictors.append(Predictor(compare.model, compare.name, options.device))
    accumulators = [MetricAccumulator.for_dataset(metric_dataset) for _ in predictors]
    trajectory = CameraTrajectory(pose_net, options.device)
    ranges = DisplayRanges.for_domain(domain)
    if options.ply_dir is not None:
        if not output.overwrite and any(options.ply_dir.glob("*.ply")):
            raise UserInputError(f"{options.ply_dir} already holds .ply files (pass --overwrite to replace them)")
        options.ply_dir.mkdir(parents=True, exist_ok=True)

    expected_poses = "dataset" if first.pose is not None else "none" if pose_net is None else "pose network"
    info = RunInfo(models=[m.name for m in models], checkpoints=[m.source for m in models],
                   dataset=first.id.dataset, sequence=reader.sequence, frames=options.frames or f"0:{len(reader)}",
                   pose_note=_POSE_NOTES[expected_poses])
    recording = Recording(output, build_blueprint(layout, first.size, ranges.depth),
                          recording_name=f"{info.dataset} {info.sequence}", frames=len(view))
    interrupted = False
    bad_frames: list[tuple[int, str]] = []
    encoders = min(4, os.cpu_count() or 2)
    with recording as rec, ThreadPoolExecutor(encoders, thread_name_prefix="encode") as pool:
        logger = RecordingLogger(rec, layout, eval_range(metric_dataset), ranges, encoder=pool)
        review = RunReview([m.name for m in models], metric_dataset)
        progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                            _FramesPerSecond(), TimeElapsedColumn(), console=console, transient=False)
        task = progress.add_task(f"{info.dataset}/{info.sequence}", total=len(view))
        # Ctrl-C counts as an interruption from the moment the file exists (its blueprint is
        # written before any frame).
        worker = frames = None
        try:
            worker = _LogWorker(logger, accumulators, review, options, ranges, output.overwrite, timings,
                                on_frame=lambda: progress.advance(task), pool=pool)
            frames = _Prefetcher(view, first, timings)
            if recording.left_behind:
                console.print(left_behind_notice(recording.left_behind), style="yellow", markup=False, soft_wrap=True)
            if output.serve:
                console.print(f"web viewer: [bold]{web_viewer_url(WEB_PORT, GRPC_PORT)}[/]", soft_wrap=True)
            if output.save is not None and not recording.footer:
                console.print(f"{len(view)} frames: writing {output.save.name} without its footer so that memory "
                              f"stays flat (--rrd-footer writes it; `rerun rrd optimize` adds it later)", soft_wrap=True)
            logger.log_setup([m.name for m in models])
            logger.log_info(info)       # replaced by the final one, with the means
            with progress:
                for position in positions:
                    try:
                        frame = frames.next()
                        tick = time.perf_counter()
                        predictions = [p.predict(frame) for p in predictors]
                    except ChadetError as exc:
                        bad_frames.append((position, str(exc)))
                        progress.console.print(f"[yellow]frame {position} skipped: {exc}[/]", soft_wrap=True)
                        logger.log_skipped(position, str(exc))
                        progress.advance(task)
                        if options.strict:
                            break
                        continue
                    timings.knockouts += predictions[0].knockout_s
                    previous_centre = trajectory.centre
                    pose = trajectory.update(frame)
                    timings.infer += time.perf_counter() - tick
                    worker.submit(position, frame, predictions, pose, previous_centre)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if frames is not None:
                frames.close()
            # Frames already inferred are logged even after Ctrl-C; a second Ctrl-C here
            # would lose them and the file's footer.
            with interrupts_deferred():
                if worker is not None:
                    worker.close()
        frames_done = worker.done if worker is not None else 0
        if interrupted:
            console.print(f"[yellow]interrupted: keeping the {frames_done} frames logged so far[/]")
        info.pose_note = _POSE_NOTES[trajectory.source]
        info.frames_done, info.interrupted = frames_done, interrupted
        info.means = {m.name: acc.mean() for m, acc in zip(models, accumulators) if acc.count}
        logger.log_info(info)
        logger.log_review(review)
    if trajectory.source == "none":
        console.print(f"[yellow]note: camera poses {_POSE_NOTES['none']}[/]")
    return RunSummary(frames_done, interrupted, time.perf_counter() - started, timings, info.means,
                      {m.name: acc.skipped for m, acc in zip(models, accumulators) if acc.skipped}, recording,
                      bad_frames, stopped_at_bad_frame=options.strict and bool(bad_frames), review=review)

