"""What the logger writes for known inputs: error maps on the evaluated pixels, fixed ranges."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import rerun as rr

from chadet_core.data.frame import Frame, FrameId
from chadet_core.evaluation.metrics import MetricAccumulator
from chadet_core.inference.predictor import Prediction
from chadet_viz.logger import DisplayRanges, FrameResult, Layout, RecordingLogger
from chadet_viz.review import review_frame

pytestmark = pytest.mark.usefixtures("rerun_strict")


def _decode(row: dict, component: str) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(bytes(row[component][0]), np.uint8), cv2.IMREAD_UNCHANGED)


@pytest.fixture
def logged(tmp_path, read_rrd):
    """One 8x16 frame: ground truth 10 m (row 0 missing, row 1 beyond KITTI's 100 m), predicted
    exact on rows 6-7, 12 m on rows 2-3 (ratio 1.2: inlier), 14 m on rows 4-5 (1.4: outlier)."""
    gt = np.full((8, 16), 10.0, np.float32)
    gt[0], gt[1] = 0.0, 150.0
    depth = np.full((8, 16), 10.0, np.float32)
    depth[2:4], depth[4:6] = 12.0, 14.0
    frame = Frame(rgb=np.zeros((8, 16, 3), np.uint8), sparse_depth=np.zeros((8, 16), np.float32),
                  K=np.array([[10.0, 0, 8], [0, 10.0, 4], [0, 0, 1]]), id=FrameId("kitti", "s", "0"), gt_depth=gt)
    path = tmp_path / "one.rrd"
    rec = rr.RecordingStream("test")
    rec.save(path)
    logger = RecordingLogger(rec, Layout("street", ground_truth=True), eval_range=(0.0, 100.0))
    prediction = Prediction(frame, "m", depth, 0.0)
    review = review_frame(0, frame, [prediction], [MetricAccumulator(0.0, 100.0)], "kitti")
    logger.log_frame(FrameResult(0, frame, prediction, np.eye(4), review))
    rec.disconnect()
    return {entity: rows[0][1] for entity, rows in read_rrd(path).items()}


def test_absolute_and_relative_errors_cover_exactly_the_evaluated_pixels(logged):
    ranges = DisplayRanges.for_domain("street")
    for entity, expected, full_scale in (("/errors/abs", (2.0, 4.0), ranges.abs_error),
                                         ("/errors/rel", (0.2, 0.4), ranges.rel_error)):   # 0.4: beyond the colours
        row = logged[entity]
        values = _decode(row, "EncodedDepthImage:blob") / row["EncodedDepthImage:meter"][0]
        step = full_scale / 256
        assert (values[:2] == 0).all()                       # no ground truth / outside the range
        np.testing.assert_allclose(values[2:4], expected[0], atol=step)
        np.testing.assert_allclose(values[4:6], expected[1], atol=step)
        np.testing.assert_allclose(values[6:], step)        # exact, yet still shown as evaluated
        # The colour range is fixed by the domain, not by this frame's errors.
        assert row["EncodedDepthImage:depth_range"][0] == [0.0, 256.0]


def test_boundary_error_covers_the_evaluated_pixels_beside_a_depth_jump(logged):
    """Rows 1 (150 m) and 2 (10 m) jump; row 1 is beyond the range and row 0 has no ground truth,
    so of the one-pixel band around the jump only rows 2-3 are scored: 2 m off, RMSE 2000 mm."""
    row = logged["/errors/boundaries"]
    values = _decode(row, "EncodedDepthImage:blob") / row["EncodedDepthImage:meter"][0]
    assert (values[:2] == 0).all() and (values[4:] == 0).all()
    np.testing.assert_allclose(values[2:4], 2.0, atol=DisplayRanges.for_domain("street").abs_error / 256)
    # The frame's boundary metrics (computed before the logger, `review.review_frame`) score
    # the same band, and the logger plots each metric it is given.
    assert logged["/metrics/rmse_boundary"]["Scalars:scalars"][0] == pytest.approx(2000.0)
    assert logged["/metrics/mae_interior"]["Scalars:scalars"][0] == pytest.approx(2000.0)   # rows 4-7: 4, 4, 0, 0 m


def test_outliers_are_red_inliers_grey_and_unevaluated_pixels_transparent(logged):
    bgra = _decode(logged["/errors/outliers"], "EncodedImage:blob")
    assert bgra.shape == (8, 16, 4)
    assert (bgra[:2, :, 3] == 0).all()
    assert (bgra[4:6] == (40, 40, 255, 255)).all()
    assert (bgra[2:4] == (110, 110, 110, 255)).all() and (bgra[6:] == (110, 110, 110, 255)).all()


def test_depth_images_are_png16_in_256ths_of_a_metre(logged):
    row = logged["/world/camera/prediction"]
    depth = _decode(row, "EncodedDepthImage:blob")
    assert depth.dtype == np.uint16 and row["EncodedDepthImage:meter"] == [256.0]
    assert depth[4, 0] == 14 * 256 and depth[0, 0] == 10 * 256
    assert row["EncodedDepthImage:depth_range"][0] == [0.0, DisplayRanges.for_domain("street").depth * 256]


def test_block_means_are_the_means_of_whole_blocks():
    from chadet_viz.encoders import pooled

    values = np.random.default_rng(0).random((37, 101)).astype(np.float32)
    means = pooled(values, 3)
    expected = values[:36, :99].reshape(12, 3, 33, 3).mean(axis=(1, 3))     # the ragged edge dropped
    assert means.shape == (12, 33) and means.dtype == np.float32
    np.testing.assert_allclose(means, expected, rtol=1e-6)
    assert pooled(values, 1) is values
