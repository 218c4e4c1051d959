"""Every reader against truncated, corrupt and wrong-kind files: each case must end in one
`ChadetError` (a one-line message at the command line) that names the damaged file, never
another exception, a traceback or a silently empty map."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import cv2
import h5py
import numpy as np
import pytest
import torch

from chadet_core.errors import ChadetError

H, W = 32, 48


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _garbage(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes())


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _text(text: str) -> Callable[[Path], None]:
    return lambda path: path.write_text(text)


def _image(array: np.ndarray) -> Callable[[Path], None]:
    return lambda path: cv2.imwrite(str(path), array)


def _npy(array: np.ndarray) -> Callable[[Path], None]:
    return lambda path: np.save(path, array)


def _read_all(reader) -> None:
    for _ in reader:
        pass


def _fails_naming(name: str, read: Callable[[], object]) -> None:
    """`read()` raises one ChadetError whose one-line message names `name`."""
    with pytest.raises(ChadetError) as caught:
        read()
    message = str(caught.value)
    assert name in message and "\n" not in message, message


# ---- the folder reader: PNG, JPEG, .npy, K.txt ------------------------------------------------

@pytest.fixture
def folder(tmp_path, make_frames):
    """image/ (PNG; frame 2 as JPEG), sparse_depth/ (PNG; frame 2 as .npy), ground_truth/, K.txt."""
    from chadet_core.data.depth_io import write_depth_png, write_rgb

    frames = make_frames(3, height=H, width=W)
    for i, frame in enumerate(frames):
        write_rgb(tmp_path / "image" / (f"{i}.jpg" if i == 2 else f"{i}.png"), frame.rgb)
        if i == 2:
            np.save(tmp_path / "sparse_depth" / "2.npy", frame.sparse_depth)
        else:
            write_depth_png(tmp_path / "sparse_depth" / f"{i}.png", frame.sparse_depth)
        write_depth_png(tmp_path / "ground_truth" / f"{i}.png", frame.gt_depth)
    np.savetxt(tmp_path / "K.txt", frames[0].K)
    return tmp_path


FOLDER_CASES = {
    "truncated RGB PNG": ("image/0.png", _truncate),
    "RGB PNG of random bytes": ("image/0.png", _garbage),
    "empty RGB PNG": ("image/0.png", _empty),
    "truncated JPEG": ("image/2.jpg", _truncate),
    "RGB of the wrong size": ("image/1.png", _image(np.zeros((H + 2, W, 3), np.uint8))),
    "8-bit sparse depth PNG": ("sparse_depth/0.png", _image(np.full((H, W), 7, np.uint8))),
    "3-channel 16-bit sparse depth": ("sparse_depth/0.png", _image(np.ones((H, W, 3), np.uint16))),
    "truncated sparse depth PNG": ("sparse_depth/1.png", _truncate),
    "sparse depth of the wrong size": ("sparse_depth/1.png", _image(np.ones((H, W + 4), np.uint16))),
    "ground truth of random bytes": ("ground_truth/0.png", _garbage),
    "truncated .npy": ("sparse_depth/2.npy", _truncate),
    ".npy of random bytes": ("sparse_depth/2.npy", _garbage),
    ".npy holding NaN": ("sparse_depth/2.npy", _npy(np.full((H, W), np.nan, np.float32))),
    ".npy holding negative depth": ("sparse_depth/2.npy", _npy(np.full((H, W), -1.0, np.float32))),
    ".npy of the wrong shape": ("sparse_depth/2.npy", _npy(np.zeros((2, H, W), np.float32))),
    ".npy of complex numbers": ("sparse_depth/2.npy", _npy(np.zeros((H, W), np.complex64))),
    ".npy that needs pickle": ("sparse_depth/2.npy", _npy(np.array([{"evil": 1}] * 4, dtype=object))),
    "K.txt with words": ("K.txt", _text("fx fy cx\n0 0 0\n0 0 1\n")),
    "K.txt with 5 numbers": ("K.txt", _text("1 2 3 4 5\n")),
    "empty K.txt": ("K.txt", _empty),
    "K.txt with a zero focal length": ("K.txt", _text("0 0 24\n0 0 16\n0 0 1\n")),
    "K.txt with NaN": ("K.txt", _text("nan 0 24\n0 40 16\n0 0 1\n")),
    "K.txt that is not text": ("K.txt", _garbage),
}


@pytest.mark.parametrize("case", sorted(FOLDER_CASES))
def test_folder_reader(case, folder):
    from chadet_core.data.folder import FolderReader

    relative, damage = FOLDER_CASES[case]
    damage(folder / relative)
    _fails_naming(Path(relative).name, lambda: _read_all(FolderReader(folder)))


# ---- KITTI: calib_cam_to_cam.txt, velodyne_raw PNGs, OXTS packets, rigid calibrations ----------

@pytest.fixture
def kitti(tmp_path, kitti_frames):
    from chadet_core.data.kitti import write_kitti_drive

    drive = write_kitti_drive(tmp_path, kitti_frames[:4], drive="0005", first_depth_id=1)
    return tmp_path, drive


def _replace_line(prefix: str, line: str) -> Callable[[Path], None]:
    def damage(path: Path) -> None:
        path.write_text("\n".join(line if old.startswith(prefix) else old for old in path.read_text().splitlines()))
    return damage


def _drop_line(prefix: str) -> Callable[[Path], None]:
    return lambda path: path.write_text("\n".join(l for l in path.read_text().splitlines() if not l.startswith(prefix)))


KITTI_CASES = {
    "calib_cam_to_cam.txt without P_rect_02": ("calib_cam_to_cam.txt", _drop_line("P_rect_02")),
    "P_rect_02 with 11 numbers": ("calib_cam_to_cam.txt", _replace_line("P_rect_02", "P_rect_02: " + " ".join(["1"] * 11))),
    "calib_cam_to_cam.txt of random bytes": ("calib_cam_to_cam.txt", _garbage),
    "truncated velodyne_raw PNG": ("velodyne_raw", _truncate),
    "8-bit velodyne_raw PNG": ("velodyne_raw", _image(np.full((H, W), 3, np.uint8))),
    "OXTS packet with letters": ("oxts", _text("north " + " ".join(["0"] * 29) + "\n")),
    "empty OXTS packet": ("oxts", _empty),
    "calib_velo_to_cam.txt without T": ("calib_velo_to_cam.txt", _drop_line("T:")),
    "calib_imu_to_velo.txt with a non-rotation": ("calib_imu_to_velo.txt",
                                                  _text("R: 2 0 0 0 1 0 0 0 1\nT: 0 0 0\n")),
}


@pytest.mark.parametrize("case", sorted(KITTI_CASES))
def test_kitti_reader(case, kitti):
    from chadet_core.data.kitti import KittiReader

    root, drive = kitti
    where, damage = KITTI_CASES[case]
    if where == "velodyne_raw":
        target = next((root / "data_depth_velodyne").rglob("0000000002.png"))
    elif where == "oxts":
        target = drive / "oxts" / "data" / "0000000002.txt"
    else:
        target = drive.parent / where
    damage(target)
    _fails_naming(target.name, lambda: _read_all(KittiReader(root, "0005", crop=None)))


# ---- VOID: split lists and absolute_pose ------------------------------------------------------

@pytest.fixture
def void(tmp_path, make_frames):
    from chadet_core.data.void import write_void_sequence

    frames = [dataclasses.replace(f, pose=np.eye(4)) for f in make_frames(3, height=H, width=W)]
    write_void_sequence(tmp_path, "office", frames, density=500, split="test")
    return tmp_path


VOID_CASES = {
    "a split list naming a missing image": ("test_image.txt", lambda p: p.write_text(p.read_text() + "void_500/data/office/image/9.png\n")),
    "a split list of random bytes": ("test_image.txt", _garbage),
    "absolute_pose with words": ("absolute_pose", _text("one 0 0 0\n0 1 0 0\n0 0 1 0\n")),
    "absolute_pose with 7 numbers": ("absolute_pose", _text("1 0 0 0 1 0 0\n")),
    "absolute_pose that is not a rotation": ("absolute_pose", _text("2 0 0 0\n0 1 0 0\n0 0 1 0\n")),
    "a truncated validity map": ("validity_map", _truncate),
}


@pytest.mark.parametrize("case", sorted(VOID_CASES))
def test_void_reader(case, void):
    from chadet_core.data.void import VoidReader

    where, damage = VOID_CASES[case]
    base = void / "void_release" / "void_500"
    if where.endswith(".txt"):
        target = base / where
    else:
        target = sorted((base / "data" / "office" / where).iterdir())[1]
    damage(target)
    _fails_naming(target.name, lambda: _read_all(VoidReader(void, density=500, split="test")))


# ---- NYUv2: the labeled .mat (HDF5) and .h5 folders ---------------------------------------------

def _labeled_mat(path: Path) -> None:
    with h5py.File(path, "w") as file:
        file["images"] = np.zeros((2, 3, W, H), np.uint8)
        file["depths"] = np.ones((2, W, H), np.float32)


def _h5(path: Path) -> None:
    with h5py.File(path, "w") as file:
        file["rgb"] = np.zeros((3, H, W), np.uint8)
        file["depth"] = np.ones((H, W), np.float32)


NYU_CASES = {
    "a .mat that is MATLAB v5, not HDF5": ("nyu.mat", _text("MATLAB 5.0 MAT-file, Platform: GLNXA64")),
    "a truncated .mat": ("nyu.mat", _truncate),
    "a .mat without depths": ("nyu.mat", lambda p: _drop_h5_key(p, "depths")),
    "a truncated .h5": ("h5/val/00001.h5", _truncate),
    "an .h5 without rgb": ("h5/val/00001.h5", lambda p: _drop_h5_key(p, "rgb")),
}


def _drop_h5_key(path: Path, key: str) -> None:
    with h5py.File(path, "a") as file:
        del file[key]


@pytest.mark.parametrize("case", sorted(NYU_CASES))
def test_nyuv2_readers(case, tmp_path):
    from chadet_core.data.open import open_reader

    _labeled_mat(tmp_path / "nyu.mat")
    (tmp_path / "h5" / "val").mkdir(parents=True)
    _h5(tmp_path / "h5" / "val" / "00001.h5")
    relative, damage = NYU_CASES[case]
    damage(tmp_path / relative)
    source = tmp_path / "nyu.mat" if relative.endswith(".mat") else tmp_path / "h5"
    _fails_naming(Path(relative).name, lambda: _read_all(open_reader("nyuv2", source, "all" if relative.endswith(".mat") else "val",
                                                                     num_points=10)))


# ---- weights, training checkpoints and ONNX models ----------------------------------------------

@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    from chadet_core.inference.weights import save_training_checkpoint, save_weights
    from chadet_core.model import Chadet, ChadetConfig

    folder = tmp_path_factory.mktemp("model_files")
    model = Chadet(ChadetConfig(channels=(8, 16, 32, 64)))
    save_weights(folder / "w.safetensors", model)
    save_training_checkpoint(folder / "checkpoint.pt", {"step": 1, "model": model.state_dict()})
    return folder


def _safetensors_without_metadata(path: Path) -> None:
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(2)}, str(path))


MODEL_CASES = {
    "truncated weights": ("w.safetensors", _truncate),
    "weights of random bytes": ("w.safetensors", _garbage),
    "a .safetensors without the network's config": ("w.safetensors", _safetensors_without_metadata),
    "a truncated training checkpoint": ("checkpoint.pt", _truncate),
    "a training checkpoint of random bytes": ("checkpoint.pt", _garbage),
    "an .onnx of random bytes": ("m.onnx", _garbage),
}


@pytest.mark.parametrize("case", sorted(MODEL_CASES))
def test_weights_checkpoints_and_onnx(case, model_files, tmp_path):
    import shutil

    from chadet_core.inference.predictor import load_depth_model
    from chadet_core.inference.weights import load_training_checkpoint, load_weights

    name, damage = MODEL_CASES[case]
    target = tmp_path / name
    if (model_files / name).exists():
        shutil.copy(model_files / name, target)
    damage(target)
    load = {"w.safetensors": load_weights, "checkpoint.pt": load_training_checkpoint,
            "m.onnx": lambda p: load_depth_model(str(p), "outdoor", "kitti")}[name]
    _fails_naming(name, lambda: load(target))

