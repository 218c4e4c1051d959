"""`chadet-viz kitti` and `chadet-viz demo` end to end: what the saved .rrd holds."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from chadet_viz.cli import app

pytestmark = pytest.mark.usefixtures("one_torch_thread", "rerun_strict")
runner = CliRunner()
H, W = 64, 224
STRIDES = (16, 8, 4, 2)      # decoder stages, coarsest first
HEADS = (4, 4, 2, 2)


def _decode(blob) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_UNCHANGED)


def _frames(rows) -> list:
    return [frame for frame, _ in rows if frame is not None]


@pytest.fixture(scope="module")
def kitti_recording(tmp_path_factory, kitti_drive, street_weights, one_torch_thread):
    import rerun as rr

    out = tmp_path_factory.mktemp("rec") / "kitti.rrd"
    previous = rr.strict_mode()
    rr.set_strict_mode(True)  # module scope: the function-scoped `rerun_strict` comes too late
    try:
        result = runner.invoke(app, ["kitti", "--seq", "0005", "--root", str(kitti_drive), "--crop", "none",
                                     "--ckpt", str(street_weights), "--save", str(out), "--max-points", "2000"])
    finally:
        rr.set_strict_mode(previous)
    assert result.exit_code == 0, result.output
    return out, result


def test_kitti_recording_has_every_entity_on_every_frame(kitti_recording, read_rrd):
    path, result = kitti_recording
    rec = read_rrd(path)
    per_frame = ["/world/camera", "/world/camera/rgb", "/world/camera/sparse", "/world/camera/sparse_to_dense",
                 "/world/camera/prediction", "/world/camera/ground_truth", "/world/points", "/world/trajectory",
                 "/errors/abs", "/errors/rel", "/errors/outliers", "/errors/boundaries",
                 *(f"/metrics/{m}" for m in ("mae", "rmse", "imae", "irmse", "rmse_boundary", "mae_boundary",
                                                "rmse_interior", "mae_interior")),
                 *(f"/stages/stage_{k}/depth" for k in range(4)),
                 *(f"/attention/stage_{k}/head_{i}/{kind}" for k in range(4) for i in range(HEADS[k])
                   for kind in ("max_weight", "entropy", "query", "output")),
                 "/world/camera/boundaries", "/world/camera/queries", "/world/camera/query_windows",
                 *(f"/zoom/{kind}" for kind in ("rgb", "ground_truth", "prediction", "error")),
                 *(f"/refinement/{m}/stage_{k}" for m in ("rmse_boundary", "mae_interior") for k in range(4)),
                 *(f"/refinement/stage_{k}/direct/{r}" for k in range(4) for r in ("boundary", "interior")),
                 "/bands/rmse", "/bands/mae"]
    for entity in per_frame:
        assert _frames(rec[entity]) == [0, 1, 2, 3], entity
    assert {"/world", "/info", "/summary", "/review/worst_frames"} <= set(rec)
    # Options not asked for leave no trace.
    assert not [e for e in rec if "compare" in e or "knockout" in e or "chain_cut" in e]
    assert f"recording: {path}" in result.output and "MAE" in result.output


def test_kitti_images_keep_their_resolution_and_attention_stays_at_feature_resolution(kitti_recording, read_rrd):
    rec = read_rrd(kitti_recording[0])
    _, rgb = rec["/world/camera/rgb"][0]
    assert rgb["EncodedImage:media_type"] == ["image/jpeg"] and _decode(rgb["EncodedImage:blob"][0]).shape == (H, W, 3)
    _, prediction = rec["/world/camera/prediction"][0]
    depth = _decode(prediction["EncodedDepthImage:blob"][0])
    assert depth.shape == (H, W) and depth.dtype == np.uint16 and prediction["EncodedDepthImage:meter"] == [256.0]
    _, pinhole = rec["/world/camera"][0]
    assert pinhole["Pinhole:resolution"] == [[W, H]]
    for k, stride in enumerate(STRIDES):
        _, stage = rec[f"/stages/stage_{k}/depth"][0]
        assert _decode(stage["EncodedDepthImage:blob"][0]).shape == (H // stride, W // stride)
        _, head = rec[f"/attention/stage_{k}/head_0/max_weight"][0]
        assert head["Tensor:data"][0]["shape"] == [H // stride, W // stride]


def test_kitti_points_respect_the_budget_and_the_map_and_trajectory_grow_a_piece_a_frame(kitti_recording, read_rrd):
    rec = read_rrd(kitti_recording[0])
    for (_, points), (_, piece) in zip(rec["/world/points"], rec["/world/map"]):
        assert 500 < len(points["Points3D:positions"]) <= 2000
        assert len(points["Points3D:colors"]) == len(points["Points3D:positions"])
        # Each frame adds an even subset of its own cloud to the map (default 4000 > 2000: all).
        assert piece["Points3D:positions"] == points["Points3D:positions"]
    assert _frames(rec["/world/map"]) == [0, 1, 2, 3]
    # One segment per frame, from the previous camera centre to this one: not the whole path.
    centres = [row["Transform3D:translation"][0] for _, row in rec["/world/camera"]]
    strips = [row["LineStrips3D:strips"][0] for _, row in rec["/world/trajectory"]]
    assert [len(strip) for strip in strips] == [2, 2, 2, 2]
    np.testing.assert_allclose(strips[0], [centres[0], centres[0]])
    for k in range(1, 4):
        np.testing.assert_allclose(strips[k], [centres[k - 1], centres[k]], atol=1e-6)


def test_kitti_cameras_follow_the_drives_oxts_motion(kitti_recording, read_rrd, kitti_frames):
    """The drive's OXTS packets were written from the synthetic street's camera poses: the
    recording's cameras (world = the first depth frame's camera, id 1) follow that motion."""
    rec = read_rrd(kitti_recording[0])
    cameras = [row for _, row in rec["/world/camera"]]
    world_from_first = np.linalg.inv(kitti_frames[1].pose)
    for k, row in enumerate(cameras, start=1):
        expected = world_from_first @ kitti_frames[k].pose
        np.testing.assert_allclose(row["Transform3D:translation"][0], expected[:3, 3], atol=0.01)
        rotation = np.array(row["Transform3D:mat3x3"][0]).reshape(3, 3).T   # stored column-major
        cos = (np.trace(rotation.T @ expected[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 0.1
    assert np.linalg.norm(expected[:3, 3]) > 1.0            # it did drive somewhere
    assert "from the dataset" in rec["/info"][-1][1]["TextDocument:text"][0]


def test_kitti_recording_tracks_the_apps_time_memory_and_open_files(kitti_recording, read_rrd):
    import resource

    rec = read_rrd(kitti_recording[0])
    value = {name: [row["Scalars:scalars"][0] for _, row in rec[f"/diagnostics/{name}"]]
             for name in ("frame_ms", "rss_mb", "open_files")}
    assert all(len(v) == 4 for v in value.values()), value
    assert all(0 < ms < 120_000 for ms in value["frame_ms"])
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024   # the test runs the app in-process
    assert all(50 < mb <= peak_mb + 1 for mb in value["rss_mb"])
    assert all(v == int(v) and 3 <= v < 10_000 for v in value["open_files"])
    from chadet_viz.diagnostics import read_diagnostics

    series = read_diagnostics(kitti_recording[0])
    assert {name: [series[name][f] for f in range(4)] for name in value} == value


def test_kitti_metrics_are_the_evaluators(kitti_recording, read_rrd, kitti_drive, street_weights):
    from chadet_core.data.open import open_reader
    from chadet_core.evaluation.metrics import compute_metrics, eval_range
    from chadet_core.inference.predictor import Predictor
    from chadet_core.inference.weights import load_weights

    rec = read_rrd(kitti_recording[0])
    predictor = Predictor(load_weights(street_weights), "chadet")
    for index, frame in enumerate(open_reader("kitti", kitti_drive, "0005", crop=None)):
        expected = compute_metrics(predictor.predict(frame).depth, frame.gt_depth, *eval_range("kitti"))
        for name, value in expected.items():
            logged = [row["Scalars:scalars"] for f, row in rec[f"/metrics/{name.lower()}"] if f == index]
            assert logged == [[pytest.approx(value, rel=1e-4)]], (index, name)
    _, info = rec["/info"][-1]
    assert "chadet (street.safetensors)" in info["TextDocument:text"][0]
    assert "Mean metrics" in info["TextDocument:text"][0]


def test_recording_stores_its_blueprint(kitti_recording, read_rrd):
    blueprint = read_rrd.blueprint(kitti_recording[0])
    views: dict[str, set[str]] = {}     # origin -> names of the views showing it
    for entity, rows in blueprint.items():
        for _, row in rows:
            if entity.startswith("/view/") and "ViewBlueprint:display_name" in row:
                origin = "/" + row["ViewBlueprint:space_origin"][0].lstrip("/")
                views.setdefault(origin, set()).add(row["ViewBlueprint:display_name"][0])
    containers = {row["ContainerBlueprint:display_name"][0] for entity, rows in blueprint.items()
                  if entity.startswith("/container/") for _, row in rows if "ContainerBlueprint:display_name" in row}
    assert views["/world/camera"] == {"RGB", "RGB, object boundaries from ground truth, query windows"}
    assert views["/world/camera/sparse"] == {"sparse input"}
    assert views["/world/camera/prediction"] == {"prediction"} and views["/errors/abs"] == {"absolute error (m)"}
    assert views["/world"] == {"3D"} and views["/metrics/mae"] == {"MAE (mm)"}
    assert views["/errors/boundaries"] == {"error at object boundaries (m)"}
    assert views["/metrics/rmse_boundary"] == {"boundary RMSE (mm)"}
    assert views["/metrics/mae_interior"] == {"interior MAE (mm)"}
    assert views["/diagnostics/rss_mb"] == {"resident memory (MB)"}
    for k in range(4):
        for i in range(HEADS[k]):
            assert views[f"/attention/stage_{k}/head_{i}/entropy"] == {f"head {i}: entropy"}
    assert {"overview", "depth & errors", "boundaries", "refinement", "app diagnostics"} <= containers
    # The 3D view shows the map and the trajectory from the first frame up to the cursor.
    (view_id,) = [e.split("/")[2] for e, rows in blueprint.items() if e.startswith("/view/")
                  for _, row in rows if row.get("ViewBlueprint:display_name") == ["3D"]]
    for entity in ("world/map", "world/trajectory"):
        (row,) = [row for _, row in blueprint[f"/view/{view_id}/ViewContents/overrides/{entity}/visualizers"]]
        assert row["VisibleTimeRanges:ranges"] == [{"timeline": "frame", "range": {"start": None, "end": 0}}]
    assert {f"stage {k} (stride {s}, window {w})" for k, (s, w) in enumerate(zip(STRIDES, (4, 4, 2, 2)))} <= containers


def test_demo_with_a_compared_baseline(tmp_path, street_weights, read_rrd):
    out = tmp_path / "demo.rrd"
    result = runner.invoke(app, ["demo", "--size", f"{H}x{W}", "--frames", "0:3:2", "--ckpt", str(street_weights),
                                 "--compare", "nearest", "--stages", "none", "--max-points", "1000", "--no-map", "--save", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_rrd(out)
    for entity in ("/world/camera/prediction", "/world/camera/compare", "/compare/difference",
                   "/metrics/mae", "/metrics/mae/compare",
                   *(f"/metrics/{m}_{r}{c}" for m in ("rmse", "mae") for r in ("boundary", "interior")
                     for c in ("", "/compare"))):
        assert _frames(rec[entity]) == [0, 2], entity
    assert not [e for e in rec if e.startswith(("/attention", "/stages", "/world/camera/sparse_to_dense", "/world/map"))]
    # The synthetic world knows its poses: the camera moves, starting at the world origin.
    translations = [row["Transform3D:translation"][0] for _, row in rec["/world/camera"]]
    assert np.allclose(translations[0], 0) and np.linalg.norm(translations[1]) > 0.5
    assert "from the dataset" in rec["/info"][-1][1]["TextDocument:text"][0]
    assert "nearest" in result.output


@pytest.fixture(scope="module")
def room_frames():
    from chadet_core.data.synthetic import SyntheticWorld

    return SyntheticWorld("room", 1_000_002, 48, 64).render_sequence(3)


def test_void_sequence_uses_its_poses_and_the_indoor_ranges(tmp_path, room_frames, room_weights, read_rrd):
    from chadet_core.data.void import write_void_sequence

    write_void_sequence(tmp_path / "data", "office", room_frames)
    out = tmp_path / "void.rrd"
    result = runner.invoke(app, ["void", "--seq", "office", "--root", str(tmp_path / "data"), "--ckpt", str(room_weights),
                                 "--stages", "3", "--heads", "0", "--save", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_rrd(out)
    assert _frames(rec["/metrics/mae"]) == [0, 1, 2]
    assert sorted(e for e in rec if e.startswith("/attention")) == [
        f"/attention/stage_3/head_0/{kind}" for kind in ("entropy", "max_weight", "output", "query")]
    first, *rest = (row["Transform3D:translation"][0] for _, row in rec["/world/camera"])
    assert np.allclose(first, 0) and all(np.linalg.norm(t) > 1e-3 for t in rest)
    assert rec["/world/camera/prediction"][0][1]["EncodedDepthImage:depth_range"][0] == [0.0, 8.0 * 256]


def _pose_less_folder(folder, frames) -> None:
    """`frames` in the own-data layout: images, sparse depth and K.txt; no ground truth, no poses."""
    from chadet_core.data.depth_io import write_depth_png, write_rgb, write_text

    for i, frame in enumerate(frames):
        write_rgb(folder / "image" / f"f{i}.png", frame.rgb)
        write_depth_png(folder / "sparse_depth" / f"f{i}.png", frame.sparse_depth)
    write_text(folder / "K.txt", "\n".join(" ".join(map(str, row)) for row in frames[0].K))


def test_folder_without_ground_truth_logs_no_errors_or_metrics(tmp_path, room_frames, room_weights, read_rrd,
                                                              monkeypatch):
    import chadet_core.inference.poses as poses

    monkeypatch.setattr(poses, "shipped_pose_weights", lambda domain: tmp_path / "none.safetensors")
    folder = tmp_path / "mine"
    _pose_less_folder(folder, room_frames)
    out = tmp_path / "folder.rrd"
    result = runner.invoke(app, ["folder", str(folder), "--domain", "room", "--ckpt", str(room_weights),
                                 "--stages", "none", "--save", str(out)])
    assert result.exit_code == 0, result.output
    assert "no ground truth: no metrics" in result.output
    rec = read_rrd(out)
    assert _frames(rec["/world/camera/prediction"]) == [0, 1, 2]
    assert not [e for e in rec if e.startswith(("/errors", "/metrics/mae", "/world/camera/ground_truth"))
                and any(f is not None for f, _ in rec[e])]
    assert "unknown" in rec["/info"][-1][1]["TextDocument:text"][0]      # no poses, no pose network
    assert "/world/map" not in rec                                      # so no map by default


@pytest.mark.parametrize("domain", ["street", "room"])
def test_a_pose_less_folder_is_mapped_with_the_shipped_pose_network(tmp_path, domain, read_rrd):
    from chadet_core.data.synthetic import SyntheticWorld
    from chadet_core.inference.poses import frame_motion, load_shipped_pose_net

    pose_net = load_shipped_pose_net(domain)
    assert pose_net is not None, f"no pose network shipped for the {domain}"
    frames = SyntheticWorld(domain, 1_000_003, *((96, 320) if domain == "street" else (96, 128))).render_sequence(4)
    folder = tmp_path / "mine"
    _pose_less_folder(folder, frames)
    out = tmp_path / "folder.rrd"
    result = runner.invoke(app, ["folder", str(folder), "--domain", domain, "--ckpt", "pullpush", "--max-points", "500",
                                 "--save", str(out)])
    assert result.exit_code == 0, result.output
    rec = read_rrd(out)
    assert "pose network" in rec["/info"][-1][1]["TextDocument:text"][0]
    assert _frames(rec["/world/map"]) == [0, 1, 2, 3]                   # on by default: the cameras are placed
    # Each camera sits where the shipped network's frame-to-frame motions, chained, put it.
    from chadet_core.data.open import open_reader

    read = open_reader("folder", folder, None)
    expected = [np.eye(4)]
    for previous, frame in zip(read, list(read)[1:]):
        expected.append(expected[-1] @ frame_motion(pose_net, frame, previous))
    logged = [np.array(row["Transform3D:translation"][0]) for _, row in rec["/world/camera"]]
    assert np.allclose(logged, [pose[:3, 3] for pose in expected], atol=1e-4)
    assert all(np.linalg.norm(t) > 1e-3 for t in logged[1:])
    points = [np.array(row["Points3D:positions"]) for _, row in rec["/world/map"]]
    assert all(len(p) > 0 for p in points)


def test_long_runs_stream_without_the_footer_unless_asked(tmp_path, street_weights, monkeypatch, read_rrd):
    import warnings

    from rerun.chunk import RrdReader

    import chadet_viz.recording as recording

    # The footer's in-memory chunk manifest grows with every frame; lower the limit so that a
    # 3-frame run counts as long.
    monkeypatch.setattr(recording, "FOOTER_MAX_FRAMES", 2)
    common = ["demo", "--size", f"{H}x{W}", "--ckpt", str(street_weights), "--stages", "none", "--max-points", "500"]

    def has_footer(path) -> bool:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")    # rerun warns about footer-less files before refusing
            try:
                RrdReader(path).store()
            except RuntimeError as error:
                assert "without footer" in str(error)
                return False
        return True

    runs = {"short": ["--frames", "0:2"], "long": ["--frames", "0:3"], "forced": ["--frames", "0:3", "--rrd-footer"],
            "refused": ["--frames", "0:2", "--no-rrd-footer"]}
    for name, options in runs.items():
        result = runner.invoke(app, common + options + ["--save", str(tmp_path / f"{name}.rrd")])
        assert result.exit_code == 0, result.output
        assert ("without its footer" in result.output) == (name in ("long", "refused")), name
    assert [has_footer(tmp_path / f"{name}.rrd") for name in runs] == [True, False, True, False]
    # Without its footer the file still holds every frame, read by streaming it.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert _frames(read_rrd(tmp_path / "long.rrd")["/world/camera/prediction"]) == [0, 1, 2]


@pytest.mark.parametrize("strict", [False, True], ids=["skip", "strict"])
def test_a_bad_frame_mid_run_loses_no_work(tmp_path, room_frames, room_weights, read_rrd, strict):
    import numpy as np

    from chadet_core.data.depth_io import write_depth_png, write_rgb, write_text

    folder = tmp_path / "mine"
    for i, frame in enumerate(room_frames):
        write_rgb(folder / "image" / f"f{i}.png", frame.rgb)
        write_depth_png(folder / "sparse_depth" / f"f{i}.png", frame.sparse_depth)
    (folder / "sparse_depth" / "f1.png").unlink()
    bad = room_frames[1].sparse_depth.copy()
    bad[2, 2] = np.nan
    np.save(folder / "sparse_depth" / "f1.npy", bad)                    # frame 1 of 0..2 is corrupt
    write_text(folder / "K.txt", "\n".join(" ".join(map(str, row)) for row in room_frames[0].K))
    out = tmp_path / "folder.rrd"
    result = runner.invoke(app, ["folder", str(folder), "--domain", "room", "--ckpt", str(room_weights),
                                 "--stages", "none", "--save", str(out), *(["--strict"] if strict else [])])
    assert "f1.npy: depth contains NaN or inf" in result.output
    rec = read_rrd(out)
    warning = rec["/diagnostics/skipped"]
    assert [f for f, _ in warning] == [1] and "f1.npy" in warning[0][1]["TextLog:text"][0]
    if strict:
        assert result.exit_code == 2 and "--strict: stopped at frame 1" in result.output
        assert _frames(rec["/world/camera/prediction"]) == [0]           # the frame done is kept
    else:
        assert result.exit_code == 0, result.output
        assert "skipped 1 frames that could not be read: 1" in result.output
        assert _frames(rec["/world/camera/prediction"]) == [0, 2]
