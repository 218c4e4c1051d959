"""The app's own stages for `chadet-viz bench`: what logging one frame into Rerun costs.

`chadet_core.benchmark` runs each case in a fresh process and imports a case's `preparer`
(`module:function`) there, so the core benchmark times this stage without depending on the app.
"""
from __future__ import annotations

import contextlib
import itertools
import tempfile
from pathlib import Path

import numpy as np

#: The preparer of the "rerun-log" stage, as `BenchCase.preparer` names it.
RERUN_LOG = "chadet_viz.bench_stages:prepare_rerun_log"


def prepare_rerun_log(case, stack: contextlib.ExitStack):
    """One frame's `RecordingLogger.log_frame` (encode every image, write to an .rrd on disk)
    with the default layout: every stage and head, ground truth, a 40k-point cloud (the app default)."""
    from chadet_core.data.frame import Frame, FrameId
    from chadet_core.evaluation.metrics import MetricAccumulator, eval_range
    from chadet_core.geometry.pointcloud import point_cloud
    from chadet_core.inference.predictor import Predictor
    from chadet_core.benchmark import default_network
    from chadet_core.model.inputs import synthetic_inputs
    from chadet_viz.blueprint import build_blueprint
    from chadet_viz.logger import DisplayRanges, FrameResult, RecordingLogger
    from chadet_viz.pipeline import PipelineOptions, make_layout
    from chadet_viz.recording import Output, Recording
    from chadet_viz.review import choose_query_pixels, review_frame

    image, sparse, K = synthetic_inputs(1, case.height, case.width)
    rgb = (image[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    gt = np.where(np.random.default_rng(0).random((case.height, case.width)) < 0.3, 30.0, 0.0).astype(np.float32)
    frame = Frame(rgb=rgb, sparse_depth=sparse[0, 0].numpy(), K=K[0].numpy().astype(np.float64),
                  id=FrameId("bench", "log", "0"), gt_depth=gt)
    model = default_network()
    prediction = Predictor(model, "chadet", inspect=True, query_pixels=choose_query_pixels(eval_range("kitti"))).predict(frame)
    ranges = DisplayRanges.for_domain("street")
    cloud = point_cloud(prediction.depth, frame.rgb, frame.K, np.eye(4), 40_000, ranges.depth)
    review = review_frame(0, frame, [prediction], [MetricAccumulator.for_dataset("kitti")], "kitti")
    layout = make_layout(model, PipelineOptions(), "street", ground_truth=True, compare=False)

    folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="chadet-bench-log-")))
    output = Output(save=folder / "bench.rrd")
    rec = stack.enter_context(Recording(output, build_blueprint(layout, frame.size, ranges.depth)))
    logger = RecordingLogger(rec, layout, eval_range("kitti"), ranges)
    counter = itertools.count()

    def log_one() -> None:
        logger.log_frame(FrameResult(index=next(counter), frame=frame, prediction=prediction, pose=np.eye(4),
                                     review=review, previous_centre=np.zeros(3), points=cloud))
        rec.flush()   # the write is part of the cost, not left to a background thread

    return log_one, lambda: {"params": 0, "gflops": None}
