"""Training augmentation: photometric changes stay images, point dropout and hiding keep depths."""
from __future__ import annotations

import numpy as np

from chadet_core.training.augment import PhotometricAugment, drop_points, split_points


def _sparse(seed: int = 100, density: float = 0.1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.where(rng.random((1, 60, 80)) < density, rng.uniform(1, 50, (1, 60, 80)), 0).astype(np.float32)


def test_photometric_augment_changes_the_image_reproducibly_within_range():
    image = np.random.default_rng(0).random((3, 40, 50)).astype(np.float32)
    augment = PhotometricAugment()
    a = augment(image, np.random.default_rng(1))
    assert a.shape == image.shape and a.dtype == np.float32 and 0 <= a.min() and a.max() <= 1
    assert np.array_equal(a, augment(image, np.random.default_rng(1)))
    assert np.abs(a - image).mean() > 0.01
    assert not np.array_equal(a, augment(image, np.random.default_rng(2)))
    # Identity ranges leave the image as it is.
    identity = PhotometricAugment((1, 1), (1, 1), (1, 1), (1, 1), (1, 1), 0.0, (0.5, 0.5), (0, 0))
    np.testing.assert_allclose(identity(image, np.random.default_rng(0)), image, atol=1e-6)


def test_drop_points_keeps_the_share_asked_and_the_depths():
    sparse = _sparse()
    kept = drop_points(sparse, 0.6, np.random.default_rng(0))
    share = (kept > 0).sum() / (sparse > 0).sum()
    assert 0.5 < share < 0.7
    assert np.array_equal(kept[kept > 0], sparse[kept > 0])


def test_split_points_partitions_the_points_and_keeps_one_visible():
    sparse = _sparse()
    visible, hidden = split_points(sparse, 0.3, np.random.default_rng(0))
    assert not ((visible > 0) & (hidden > 0)).any()
    np.testing.assert_array_equal(visible + hidden, sparse)
    assert 0.2 < (hidden > 0).sum() / (sparse > 0).sum() < 0.4
    one = np.zeros((1, 5, 5), np.float32)
    one[0, 2, 2] = 3.0
    visible, hidden = split_points(one, 0.99, np.random.default_rng(0))
    assert visible[0, 2, 2] == 3.0 and not hidden.any()
