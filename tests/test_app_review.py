"""The boundary and refinement review, read back from a saved recording and checked against the
evaluator's numbers on the same frames: boundary / interior metrics per model and per decoder
stage, head contributions, error by distance, query pixels and windows, float attention maps,
worst-region zooms, the run summary and the worst frames."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from chadet_viz.cli import app

pytestmark = pytest.mark.usefixtures("one_torch_thread", "rerun_strict")
runner = CliRunner()
HEADS = (4, 4, 2, 2)
STRIDES = (16, 8, 4, 2)
WINDOWS = (4, 4, 2, 2)


def _decode(blob) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_UNCHANGED)


def _at(rec, entity: str, frame: int) -> dict:
    (row,) = [row for f, row in rec[entity] if f == frame]
    return row


def _tensor(row: dict, component: str) -> np.ndarray:
    (data,) = row[component]
    return np.asarray(data["buffer"], np.float64).reshape(data["shape"])


@pytest.fixture(scope="module")
def reviewed(tmp_path_factory, kitti_drive, street_weights, one_torch_thread):
    """`chadet-viz kitti` with knock-outs and a compared baseline into a saved .rrd, and the
    frames, the model and the output it ran on."""
    import rerun as rr

    from chadet_core.data.open import open_reader
    from chadet_core.inference.weights import load_weights

    out = tmp_path_factory.mktemp("review") / "kitti.rrd"
    previous = rr.strict_mode()
    rr.set_strict_mode(True)
    try:
        result = runner.invoke(app, ["kitti", "--seq", "0005", "--root", str(kitti_drive), "--crop", "none",
                                     "--ckpt", str(street_weights), "--compare", "nearest", "--knockouts",
                                     "--save", str(out), "--max-points", "500"])
    finally:
        rr.set_strict_mode(previous)
    assert result.exit_code == 0, result.output
    frames = list(open_reader("kitti", kitti_drive, "0005", crop=None))
    return out, result.output, frames, load_weights(street_weights)


@pytest.fixture(scope="module")
def inspected(reviewed):
    """Each frame's prediction as the library makes it, with knock-outs and automatic queries."""
    from chadet_core.evaluation.metrics import eval_range
    from chadet_core.inference.predictor import Predictor
    from chadet_viz.review import choose_query_pixels

    _, _, frames, model = reviewed
    predictor = Predictor(model, "chadet", inspect=True, knockouts=True,
                          query_pixels=choose_query_pixels(eval_range("kitti")))
    return [predictor.predict(frame) for frame in frames]


def test_boundary_and_interior_metrics_are_the_evaluators_for_both_models(reviewed, read_rrd):
    from chadet_core.evaluation.evaluate import evaluate
    from chadet_core.inference.predictor import Predictor, load_depth_model

    path, _, frames, model = reviewed
    rec = read_rrd(path)
    baseline, _ = load_depth_model("nearest", "street", "kitti")
    for role, network in (("", model), ("/compare", baseline)):
        for index, frame in enumerate(frames):
            report = evaluate(Predictor(network, "m"), [frame], "kitti", params=0)
            for name in ("RMSE_boundary", "MAE_boundary", "RMSE_interior", "MAE_interior", "RMSE", "MAE"):
                logged = _at(rec, f"/metrics/{name.lower()}{role}", index)["Scalars:scalars"]
                assert logged == [pytest.approx(report.metrics[name], rel=1e-6)], (role, index, name)


def test_each_stage_is_scored_like_the_evaluator_and_plotted_coarse_to_fine(reviewed, read_rrd):
    from chadet_core.evaluation.evaluate import evaluate
    from chadet_core.inference.predictor import Predictor

    path, _, frames, model = reviewed
    rec = read_rrd(path)
    for index, frame in enumerate(frames):
        report = evaluate(Predictor(model, "m", stage_depths=True), [frame], "kitti", params=0)
        assert [s["stride"] for s in report.stages] == list(STRIDES)
        for k, stage in enumerate(report.stages):
            for name in ("RMSE_boundary", "MAE_boundary", "RMSE_interior", "MAE_interior"):
                logged = _at(rec, f"/refinement/{name.lower()}/stage_{k}", index)["Scalars:scalars"]
                assert logged == [pytest.approx(stage[name], rel=1e-5)], (index, k, name)
        output = _at(rec, "/refinement/rmse_boundary/output", index)["Scalars:scalars"]
        assert output == [pytest.approx(report.metrics["RMSE_boundary"], rel=1e-6)]
    series = {row["SeriesLines:names"][0] for e in rec if e.startswith("/refinement/rmse_boundary/")
              for f, row in rec[e] if f is None}
    assert series == {*(f"stage {k} (stride {s})" for k, s in enumerate(STRIDES)), "output"}


def test_head_bars_are_the_mean_change_on_boundary_and_interior(reviewed, inspected, read_rrd):
    from chadet_core.evaluation.boundaries import frame_boundaries, mean_change_mm

    path, _, frames, _ = reviewed
    rec = read_rrd(path)
    for index, (frame, prediction) in enumerate(zip(frames, inspected)):
        boundaries = frame_boundaries(frame.gt_depth, prediction.depth, 0.0, 100.0)
        for effect, changes in (("direct", prediction.contributions), ("knockout", prediction.knockouts)):
            for k, heads in enumerate(HEADS):
                for region, offset in (("boundary", -0.2), ("interior", 0.2)):
                    row = _at(rec, f"/refinement/stage_{k}/{effect}/{region}", index)
                    expected = [mean_change_mm(changes[(k, h)], boundaries)[region] for h in range(heads)]
                    np.testing.assert_allclose(_tensor(row, "BarChart:values"), expected, rtol=1e-5)
                    np.testing.assert_allclose(_tensor(row, "BarChart:abscissa"), np.arange(heads) + offset, atol=1e-6)
        chain = _tensor(_at(rec, "/refinement/chain_cut", index), "BarChart:values")
        expected = mean_change_mm(prediction.chain_cut, boundaries)
        np.testing.assert_allclose(chain, [expected["boundary"], expected["interior"]], rtol=1e-5)
        # Knock-outs change the output: each differs from the others and from the direct share.
        assert len({round(float(np.abs(c).sum()), 6) for c in prediction.knockouts.values()}) == sum(HEADS)


def test_query_pixels_are_the_worst_boundary_errors_with_a_window_per_stage(reviewed, inspected, read_rrd):
    from chadet_core.evaluation.boundaries import frame_boundaries

    path, _, frames, _ = reviewed
    rec = read_rrd(path)
    for index, (frame, prediction) in enumerate(zip(frames, inspected)):
        queries = _at(rec, "/world/camera/queries", index)
        pixels = [tuple(map(int, p)) for p in queries["Points2D:positions"]]
        assert pixels == prediction.query_pixels and 1 <= len(pixels) <= 4
        boundaries = frame_boundaries(frame.gt_depth, prediction.depth, 0.0, 100.0)
        error = np.where(boundaries.boundary, np.abs(prediction.depth - frame.gt_depth), -1.0)
        u, v = pixels[0]
        assert boundaries.boundary[v, u] and error[v, u] == error.max()
        windows = _at(rec, "/world/camera/query_windows", index)
        assert len(windows["Boxes2D:centers"]) == 4 * len(pixels)
        for (cx, cy), (hw, hh), label in zip(windows["Boxes2D:centers"], windows["Boxes2D:half_sizes"],
                                             windows["Boxes2D:labels"]):
            q, stride = int(label.split()[0][1:]), int(label.split()[1][1:])
            qu, qv = pixels[q]
            assert abs(qu - cx) <= hw and abs(qv - cy) <= hh           # the window holds its query pixel
            assert 2 * hw <= WINDOWS[STRIDES.index(stride)] * stride


def test_attention_maps_are_float_tensors_and_diverging_ones_symmetric(reviewed, inspected, read_rrd):
    path, _, _, _ = reviewed
    rec = read_rrd(path)
    prediction = inspected[0]
    for k, heads in enumerate(HEADS):
        for i in range(heads):
            head = prediction.stages[k].heads[i]
            row = _at(rec, f"/attention/stage_{k}/head_{i}/max_weight", 0)
            assert row["Tensor:value_range"] == [[0.0, 1.0]]
            # 64x224 frames: every stage's map is below the pooling threshold, so it is exact.
            np.testing.assert_allclose(_tensor(row, "Tensor:data"), head.max_weight, atol=1e-3)
            query = _tensor(_at(rec, f"/attention/stage_{k}/head_{i}/query", 0), "Tensor:data")
            np.testing.assert_allclose(query, np.concatenate(list(head.query_weights), axis=1), atol=1e-3)
            assert query.shape == (WINDOWS[k], WINDOWS[k] * len(prediction.query_pixels))
            knockout = _at(rec, f"/attention/stage_{k}/head_{i}/knockout", 0)
            low, high = knockout["Tensor:value_range"][0]
            assert low == -high and high == 1.0
    _, blueprint_names = _blueprint_views(read_rrd, path)
    assert "head 0: knock-out change (m, ±1)" in blueprint_names
    assert "prediction - compared (m, ±5)" in blueprint_names


def test_worst_region_zooms_crop_every_map_at_the_largest_boundary_error(reviewed, inspected, read_rrd):
    from chadet_core.evaluation.boundaries import frame_boundaries, worst_region
    from chadet_core.evaluation.metrics import eval_mask
    from chadet_viz.review import ZOOM_SHARE

    path, _, frames, _ = reviewed
    rec = read_rrd(path)
    for index, (frame, prediction) in enumerate(zip(frames, inspected)):
        boundaries = frame_boundaries(frame.gt_depth, prediction.depth, 0.0, 100.0)
        x0, y0, x1, y1 = worst_region(np.square(prediction.depth - frame.gt_depth), boundaries,
                                      int(ZOOM_SHARE * min(frame.size)))
        rgb = _decode(_at(rec, "/zoom/rgb", index)["EncodedImage:blob"][0])
        assert rgb.shape == (y1 - y0, x1 - x0, 3)
        gt = _decode(_at(rec, "/zoom/ground_truth", index)["EncodedDepthImage:blob"][0])
        np.testing.assert_array_equal(gt, np.round(frame.gt_depth[y0:y1, x0:x1] * 256).astype(np.uint16))
        for kind in ("prediction", "error", "compare", "compare_error"):
            assert _decode(_at(rec, f"/zoom/{kind}", index)["EncodedDepthImage:blob"][0]).shape == (y1 - y0, x1 - x0)
        error = _at(rec, "/zoom/error", index)
        steps = error["EncodedDepthImage:meter"][0]
        levels = _decode(error["EncodedDepthImage:blob"][0]) / steps
        gt_crop = frame.gt_depth[y0:y1, x0:x1]
        evaluated = eval_mask(gt_crop, 0.0, 100.0)
        expected = np.where(evaluated, np.clip(np.abs(prediction.depth[y0:y1, x0:x1] - gt_crop), 1 / steps, None), 0.0)
        np.testing.assert_allclose(levels, expected, atol=0.51 / steps)


def test_error_by_depth_band_is_the_evaluators(reviewed, read_rrd):
    from chadet_core.evaluation.bands import band_metrics, depth_bands
    from chadet_core.inference.predictor import Predictor, load_depth_model

    path, _, frames, model = reviewed
    rec = read_rrd(path)
    baseline, _ = load_depth_model("nearest", "street", "kitti")
    for role, network in (("", model), ("/compare", baseline)):
        predictor = Predictor(network, "m")
        for index, frame in enumerate(frames):
            bands = band_metrics(predictor.predict(frame).depth, frame.gt_depth, 0.0, 100.0, depth_bands("kitti"))
            row = _at(rec, f"/bands/rmse{role}", index)
            np.testing.assert_allclose(_tensor(row, "BarChart:values"), [b.get("RMSE", 0.0) for b in bands], rtol=1e-6)
            offset = 2.5 if role == "" else 7.5
            np.testing.assert_allclose(_tensor(row, "BarChart:abscissa"), [b["band"][0] + offset for b in bands])


def test_summary_ranks_the_worst_frames_and_marks_them_on_the_timeline(reviewed, read_rrd):
    from chadet_core.evaluation.metrics import region_metrics
    from chadet_core.inference.predictor import Predictor

    path, output, frames, model = reviewed
    rec = read_rrd(path)
    predictor = Predictor(model, "m")
    boundary = [region_metrics(predictor.predict(f).depth, f.gt_depth, 0.0, 100.0)["RMSE_boundary"] for f in frames]
    ranked = sorted(range(len(frames)), key=lambda i: -boundary[i])
    markers = {f: row["TextLog:text"][0] for f, row in rec["/review/worst_frames"]}
    assert sorted(markers, key=lambda f: int(markers[f].split("#")[1].split()[0])) == ranked
    (_, summary), = [(f, row) for f, row in rec["/summary"]]
    text = summary["TextDocument:text"][0]
    for heading in ("### Models", "### Decoder stages", "### Heads: direct contribution", "### Heads: knock-out",
                    "### Chain cut", "### Error by distance", "### Worst frames by boundary RMSE"):
        assert heading in text and heading.lstrip("# ") in output, heading
    worst_rows = [line for line in text.splitlines() if line.startswith("| 1 | ")]
    assert f"| 1 | {ranked[0]} | {boundary[ranked[0]]:.0f} |" in worst_rows
    assert "knock-outs and chain cut:" in output and "ms a frame" in output


def _blueprint_views(read_rrd, path) -> tuple[set[str], set[str]]:
    blueprint = read_rrd.blueprint(path)
    containers = {row["ContainerBlueprint:display_name"][0] for e, rows in blueprint.items()
                  if e.startswith("/container/") for _, row in rows if "ContainerBlueprint:display_name" in row}
    views = {row["ViewBlueprint:display_name"][0] for e, rows in blueprint.items()
             if e.startswith("/view/") for _, row in rows if "ViewBlueprint:display_name" in row}
    return containers, views


def test_blueprint_has_the_boundaries_and_refinement_tabs(reviewed, read_rrd):
    containers, views = _blueprint_views(read_rrd, reviewed[0])
    assert {"boundaries", "refinement"} <= containers
    assert "RGB, object boundaries from ground truth, query windows" in views
    assert {f"worst region: {k}" for k in ("rgb", "ground truth", "prediction", "error", "compare", "compare error")} <= views
    assert "RMSE by depth band (mm; x: metres)" in views and "worst frames (boundary RMSE)" in views
    assert {f"boundary RMSE (mm) per stage, coarse to fine", "run summary"} <= views
    assert all(any(v.startswith(f"stage {k} (stride {s}): {kind}") for v in views)
               for k, s in enumerate(STRIDES) for kind in ("direct contribution", "knock-out change"))


def test_without_ground_truth_the_overlay_comes_from_the_prediction(tmp_path, make_frames, room_weights, read_rrd):
    from chadet_core.data.depth_io import write_depth_png, write_rgb, write_text
    from chadet_core.data.synthetic import SyntheticWorld
    from chadet_core.evaluation.boundaries import frame_boundaries
    from chadet_core.inference.predictor import Predictor
    from chadet_core.inference.weights import load_weights

    frames = SyntheticWorld("room", 1_000_002, 48, 64).render_sequence(2)
    folder = tmp_path / "mine"
    for i, frame in enumerate(frames):
        write_rgb(folder / "image" / f"f{i}.png", frame.rgb)
        write_depth_png(folder / "sparse_depth" / f"f{i}.png", frame.sparse_depth)
    write_text(folder / "K.txt", "\n".join(" ".join(map(str, row)) for row in frames[0].K))
    out = tmp_path / "folder.rrd"
    result = runner.invoke(app, ["folder", str(folder), "--domain", "room", "--ckpt", str(room_weights),
                                 "--save", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_rrd(out)
    from chadet_core.data.open import open_reader

    model = load_weights(room_weights)
    for index, frame in enumerate(open_reader("folder", folder)):
        depth = Predictor(model, "m").predict(frame).depth
        overlay = _decode(_at(rec, "/world/camera/boundaries", index)["EncodedImage:blob"][0])    # BGRA
        boundary = frame_boundaries(None, depth, 0.2, 5.0).boundary
        assert boundary.any() and not boundary.all()
        np.testing.assert_array_equal(overlay[..., 3] > 0, boundary)           # transparent elsewhere
    assert not [e for e in rec if e.startswith(("/metrics/rmse_boundary", "/refinement/rmse", "/zoom", "/bands"))]
    assert "/refinement/stage_0/direct/boundary" in rec                   # head changes need no ground truth
    containers, views = _blueprint_views(read_rrd, out)
    assert "RGB, object boundaries from the prediction's depth jumps (no ground truth), query windows" in views


def test_any_tab_can_open_first(untrained_chadet):
    """`benchmarks/review_view.py` opens the review tabs this way for its screenshots."""
    from chadet_viz.blueprint import build_blueprint
    from chadet_viz.pipeline import PipelineOptions, make_layout

    layout = make_layout(untrained_chadet(), PipelineOptions(), "street", ground_truth=True, compare=False)
    for tab in ("overview", "boundaries", "refinement", "stage 3 (stride 2, window 2)"):
        assert build_blueprint(layout, (64, 224), 80.0, active_tab=tab).root_container.active_tab == \
            ["overview", "depth & errors", "boundaries", "refinement", *(f"stage {k}" for k in range(4))].index(
                tab.split(" (")[0])
    with pytest.raises(ValueError, match="no tab named 'nope': the tabs are overview, depth & errors, boundaries"):
        build_blueprint(layout, (64, 224), 80.0, active_tab="nope")
