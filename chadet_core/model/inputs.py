"""Input checks for the network: errors name the input and what was expected."""
from __future__ import annotations

import torch

from chadet_core.errors import UserInputError


def validate_inputs(image: torch.Tensor, sparse: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Check and normalise (image, sparse, K); a (3, 3) K is broadcast over the batch.

    Raises:
        ValueError: wrong type, rank, shape or dtype; H/W mismatch; NaN/inf; negative depth;
            image outside [0, 1]; K not 3x3 or with non-positive focal lengths.
    """
    for name, t in (("image", image), ("sparse depth", sparse), ("K", K)):
        if not isinstance(t, torch.Tensor):
            raise UserInputError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if not t.is_floating_point():
            raise UserInputError(f"{name} must be a floating-point tensor, got {t.dtype}")
    if image.ndim != 4 or image.shape[1] != 3:
        raise UserInputError(f"image must be (B, 3, H, W), got {tuple(image.shape)}")
    if sparse.ndim != 4 or sparse.shape[1] != 1:
        raise UserInputError(f"sparse depth must be (B, 1, H, W), got {tuple(sparse.shape)}")
    if sparse.shape[0] != image.shape[0] or sparse.shape[-2:] != image.shape[-2:]:
        raise UserInputError(f"sparse depth {tuple(sparse.shape)} does not match image {tuple(image.shape)} "
                         "(batch, height and width must agree)")
    if K.shape == (3, 3):
        K = K.expand(image.shape[0], 3, 3)
    if K.ndim != 3 or K.shape[1:] != (3, 3) or K.shape[0] != image.shape[0]:
        raise UserInputError(f"K must be (B, 3, 3) or (3, 3) with B = {image.shape[0]}, got {tuple(K.shape)}")
    if torch.compiler.is_exporting():
        # An exported graph cannot branch on values; `OnnxDepthModel` runs the checks below on the host.
        return image, sparse, K.to(image.dtype)
    if not torch.isfinite(image).all():
        raise UserInputError("image contains NaN or inf")
    if image.min() < -1e-3 or image.max() > 1 + 1e-3:
        raise UserInputError(f"image must be in [0, 1], got [{image.min():.3g}, {image.max():.3g}] "
                         "(divide uint8 images by 255)")
    if not torch.isfinite(sparse).all():
        raise UserInputError("sparse depth contains NaN or inf (use 0 for missing points)")
    if (sparse < 0).any():
        raise UserInputError("sparse depth contains negative values (expected metres, 0 = missing)")
    if not torch.isfinite(K).all() or (K[:, 0, 0] <= 0).any() or (K[:, 1, 1] <= 0).any():
        raise UserInputError("K must be finite with positive focal lengths fx = K[0,0], fy = K[1,1]")
    return image, sparse, K.to(image.dtype)


def synthetic_inputs(batch: int, height: int, width: int, density: float = 0.05, seed: int = 0):
    """A KITTI-like input: random image, `density` of pixels with depth in 2-80 m, KITTI-ish K."""
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 3, height, width, generator=g)
    sparse = (torch.rand(batch, 1, height, width, generator=g) < density) * (2 + 78 * torch.rand(batch, 1, height, width, generator=g))
    f = 0.59 * width
    K = torch.tensor([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1.0]]).expand(batch, 3, 3).clone()
    return image, sparse, K
