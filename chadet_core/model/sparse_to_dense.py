"""Sparse-to-dense module (after KBNet, Wong and Soatto 2021): multi-scale min/max pooling of the
valid sparse depth, and optionally a pull-push interpolation of it, fused by 1x1 convolutions
into a quasi-dense map and features."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _max_pool_rows(x: torch.Tensor, size: int) -> torch.Tensor:
    """Stride-1 'same' max pool along the last dim (padding counts as -inf)."""
    if torch.compiler.is_exporting():
        # max_pool1d specialises symbolic export sizes, so use a (1, size) 2-D pool; the explicit
        # -inf pad because ONNX MaxPool pads with the lowest finite float, which beats -inf.
        return F.max_pool2d(F.pad(x, (size // 2, size // 2), value=float("-inf")), (1, size), 1)
    shape = x.shape
    return F.max_pool1d(x.reshape(-1, 1, shape[-1]), size, 1, size // 2).reshape(shape)


def _max_pool_columns(x: torch.Tensor, size: int) -> torch.Tensor:
    """Stride-1 'same' max pool along dim -2 (padding counts as -inf), by doubling: the max over
    2w rows is the max of two w-row maxima w apart, so at most floor(log2(size)) + 1 elementwise maxima of
    whole rows, which are contiguous (a transposed max_pool1d reads the map column by column)."""
    rows = x.shape[-2]
    current = F.pad(x, (0, 0, size // 2, size // 2), value=float("-inf"))
    width = 1
    while 2 * width <= size:
        current = torch.maximum(current[..., :-width, :], current[..., width:, :])
        width *= 2
    if width < size:
        rest = size - width
        current = torch.maximum(current[..., :-rest, :], current[..., rest:, :])
    return current[..., :rows, :]


def _max_pool_same(x: torch.Tensor, size: int) -> torch.Tensor:
    """Stride-1 'same' max pool with a size x size window, as two 1-D passes: O(2k), not O(k^2),
    and CPU max_pool1d is far faster than max_pool2d on one-channel maps."""
    if torch.compiler.is_exporting():
        # The form the ONNX export tests check; the doubling's slices of symbolic sizes were not tried there.
        x = _max_pool_rows(x, size)
        return _max_pool_rows(x.transpose(-1, -2), size).transpose(-1, -2)
    return _max_pool_columns(_max_pool_rows(x, size), size)


def _nested_max_pools(x: torch.Tensor, sizes: tuple[int, ...]) -> dict[int, torch.Tensor]:
    """Max pools at every size, each grown from the next smaller one: a k2 window is a
    (k2 - k1 + 1) window of k1 windows, so the costs add up to the largest size, not the sum."""
    pools, done, current = {}, 1, x
    for size in sorted(set(sizes)):
        current = _max_pool_same(current, size - done + 1)
        pools[size], done = current, size
    return pools


def valid_min_max_pools(sparse: torch.Tensor, min_sizes: tuple[int, ...], max_sizes: tuple[int, ...]) -> torch.Tensor:
    """Min and max of the valid (> 0) depths in square windows; 0 where a window holds none.

    Empty pixels must not win a min-pool, so they enter as -inf in a max-pool of -depth.

    Args:
        sparse: (B, 1, H, W) metres, 0 = missing.
    Returns:
        (B, len(min_sizes) + len(max_sizes), H, W) metres, in the order of the sizes given.
    """
    valid = sparse > 0
    empty = torch.full_like(sparse, float("-inf"))
    mins = _nested_max_pools(torch.where(valid, -sparse, empty), min_sizes)
    maxs = _nested_max_pools(torch.where(valid, sparse, empty), max_sizes)
    stacked = torch.cat([-mins[k] for k in min_sizes] + [maxs[k] for k in max_sizes], dim=1)
    return torch.where(torch.isfinite(stacked), stacked, torch.zeros_like(stacked))


#: Initial softmax-logit lead of the pull-push map over the other candidates: with the 7 or 5
#: other maps of the KITTI and indoor pools it starts with about 87 or 90 % of the weight.
INTERPOLATION_START_LOGIT = 4.0
#: Separable (1, 3, 3, 1) / 8 tent: the pull-push reduction filter; smoother fills than a 2x2 box.
_TENT = torch.tensor([1.0, 3.0, 3.0, 1.0]) / 8.0
#: Where the tent's four children sit relative to their parent's centre, in parent cells.
_CHILD_OFFSETS = (torch.arange(4.0) - 1.5) / 2.0
#: Pyramid levels of the pull-push interpolation: a 2048 px image reduces to one pixel.
PULL_PUSH_LEVELS = 11
#: Ridge on the planes' (u, v) covariance, in squared cell widths: a cell whose points are
#: (nearly) collinear, like one LiDAR beam, gets a flat plane across them instead of a tilt.
PLANE_RIDGE = 1e-3


def _reduce(x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """Stride-2 4x4 filter; the (1, 2) pad gives ceil(n / 2) outputs, centred like 2x2 pooling."""
    return F.conv2d(F.pad(x, (1, 2, 1, 2)), kernel, stride=2)


def _pull_means(sparse: torch.Tensor, confidence: float, levels: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per level: each cell's weighted mean depth and its weight."""
    kernel = (_TENT[:, None] * _TENT[None, :] * 4.0).to(sparse).view(1, 1, 4, 4)   # x4: sums, not means
    weight = (sparse > 0).to(sparse.dtype)
    means, weights = [sparse * weight], [weight]
    for _ in range(levels):
        count = _reduce(weights[-1], kernel)
        means.append(_reduce(means[-1] * weights[-1], kernel) / count.clamp(min=1e-12))
        weights.append((count * confidence).clamp(max=1.0))
    return means, weights


#: The plane moments, in the channel order `_moment_reduction` mixes them.
_MOMENTS = ("n", "su", "sv", "suu", "svv", "suv", "sz", "suz", "svz")


def _moment_reduction() -> torch.Tensor:
    """(9, 9, 4, 4) kernel that reduces the moments of the points one level, re-expressing them
    in each parent cell's coordinates: a child's coordinate x becomes x / 2 + its offset, so e.g.
    suu' = sum(t * (suu / 4 + du * su + du^2 * n)) over the tent's taps t."""
    t = _TENT[:, None] * _TENT[None, :] * 4.0          # x4: sums, not means
    du, dv = _CHILD_OFFSETS[None, :].expand(4, 4), _CHILD_OFFSETS[:, None].expand(4, 4)
    terms = {   # output moment: [(input moment, tap weights), ...]
        "n": [("n", t)],
        "su": [("su", t / 2), ("n", t * du)],
        "sv": [("sv", t / 2), ("n", t * dv)],
        "suu": [("suu", t / 4), ("su", t * du), ("n", t * du * du)],
        "svv": [("svv", t / 4), ("sv", t * dv), ("n", t * dv * dv)],
        "suv": [("suv", t / 4), ("sv", t * du / 2), ("su", t * dv / 2), ("n", t * du * dv)],
        "sz": [("sz", t)],
        "suz": [("suz", t / 2), ("sz", t * du)],
        "svz": [("svz", t / 2), ("sz", t * dv)],
    }
    kernel = torch.zeros(len(_MOMENTS), len(_MOMENTS), 4, 4)
    for out, parts in terms.items():
        for source, taps in parts:
            kernel[_MOMENTS.index(out), _MOMENTS.index(source)] = taps
    return kernel


_MOMENT_REDUCTION = _moment_reduction()


def _pull_planes(sparse: torch.Tensor, confidence: float, levels: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per level: the depth at each cell's centre of the least-squares plane z(u, v) through the
    points it covers (clamped to their depth range), and its weight.

    The plane comes from the points' moments (count, first and second moments of u, v, z),
    accumulated level by level in the coordinates of each cell (centre 0, one cell wide) so that
    float32 keeps its precision at every scale; one 9-channel convolution reduces them all.
    """
    kernel = _MOMENT_REDUCTION.to(sparse)
    weight = (sparse > 0).to(sparse.dtype)
    zero = torch.zeros_like(sparse)
    # A point sits at its pixel's centre: only its count and depth moments are non-zero.
    moments = torch.cat([weight, zero, zero, zero, zero, zero, sparse * weight, zero, zero], dim=1)
    high = torch.where(weight > 0, sparse, torch.full_like(sparse, -1e9))
    low = torch.where(weight > 0, sparse, torch.full_like(sparse, 1e9))
    values, weights = [sparse * weight], [weight]
    for _ in range(levels):
        moments = _reduce(moments, kernel)
        n, su, sv, suu, svv, suv, sz, suz, svz = moments.unbind(dim=1)
        count = n.clamp(min=1e-12)
        mu, mv, mz = su / count, sv / count, sz / count
        cuu, cvv, cuv = suu / count - mu * mu + PLANE_RIDGE, svv / count - mv * mv + PLANE_RIDGE, suv / count - mu * mv
        cuz, cvz = suz / count - mu * mz, svz / count - mv * mz
        det = cuu * cvv - cuv * cuv
        slope_u, slope_v = (cvv * cuz - cuv * cvz) / det, (cuu * cvz - cuv * cuz) / det
        high = F.max_pool2d(F.pad(high, (1, 2, 1, 2), value=-1e9), 4, 2)
        low = -F.max_pool2d(F.pad(-low, (1, 2, 1, 2), value=-1e9), 4, 2)
        centre = (mz - slope_u * mu - slope_v * mv).unsqueeze(1)
        values.append(torch.minimum(torch.maximum(centre, low), high))
        weights.append((n.unsqueeze(1) * confidence).clamp(max=1.0))
    return values, weights


def pull_push(sparse: torch.Tensor, confidence: float, planes: bool = False, levels: int = PULL_PUSH_LEVELS) -> torch.Tensor:
    """Interpolate sparse depth by pull-push (Gortler et al. 1996, "The Lumigraph"): exportable,
    nothing learned, about linear cost.

    Pull: halve the resolution `levels` times with a tent filter, carrying each cell's depth and
    its weight (the filtered point count times `confidence`, clipped to 1). The depth is the
    points' weighted mean or, with `planes`, their least-squares plane evaluated at the cell's
    centre (first order: planar surfaces, walls and floors, come out flat instead of bowed
    towards their points). Push: from the coarsest level back up, each pixel keeps its own depth
    in proportion to its weight and takes the (bilinearly upsampled) coarser fill for the rest.
    Known points (weight 1) are kept exactly; a larger `confidence` trusts a coarse cell holding
    few points more, giving sharper but blockier fills. Without `planes` the result is a weighted
    mean of the points everywhere; with them it stays within the depths of each level's cells.

    Shapes: sparse (B, 1, H, W) metres (0 = missing) -> (B, 1, H, W) metres; 0 only where no
    point is within the coarsest level's reach (never when H, W <= 2 ** levels).
    """
    values, weights = (_pull_planes if planes else _pull_means)(sparse, confidence, levels)
    filled = values[-1] * (weights[-1] > 0)
    for value, weight in zip(reversed(values[:-1]), reversed(weights[:-1])):
        coarse = F.interpolate(filled, size=value.shape[-2:], mode="bilinear", align_corners=False)
        filled = weight * value + (1.0 - weight) * coarse
    return filled


class SparseToDense(nn.Module):
    """Quasi-dense depth and features from sparse depth.

    The quasi-dense map is a per-pixel convex combination (softmax weights from 1x1 convs) of
    the sparse input, its non-empty pooled maps and, with `pull_push_confidence` > 0, its
    pull-push interpolation, so it stays within the observed depths. Without the interpolation
    it is 0 where no point lies within the largest window; with it, it is dense, and the
    interpolation starts with most of the weight (the pools then learn where to override it,
    e.g. a min-pool keeping a foreground edge).

    Shapes: sparse (B, 1, H, W) metres -> quasi_dense (B, 1, H, W) metres,
        features (B, out_channels, H, W).
    """

    def __init__(
        self,
        min_sizes: tuple[int, ...],
        max_sizes: tuple[int, ...],
        max_depth: float,
        out_channels: int = 8,
        pull_push_confidence: float = 0.0,
        pull_push_planes: bool = False,
    ) -> None:
        super().__init__()
        self.min_sizes, self.max_sizes = tuple(min_sizes), tuple(max_sizes)
        self.max_depth = max_depth
        self.pull_push_confidence = pull_push_confidence
        self.pull_push_planes = pull_push_planes
        n_maps = self.num_candidates
        # `forward` runs these layers one by one (`_pointwise`); the Sequential keeps the weights'
        # names those of every file written so far.
        self.fuse = nn.Sequential(
            nn.Conv2d(2 * n_maps, 16, 1), nn.ReLU(inplace=True),
            nn.Conv2d(16, 16, 1), nn.ReLU(inplace=True),
        )
        self.weights = nn.Conv2d(16, n_maps, 1)
        self.features = nn.Conv2d(16, out_channels, 1)
        if self.dense:
            with torch.no_grad():
                self.weights.bias[-1] += INTERPOLATION_START_LOGIT

    @property
    def dense(self) -> bool:
        """Whether the pull-push map is among the candidates, so that the quasi-dense map covers
        every pixel that any point can reach."""
        return self.pull_push_confidence > 0

    @property
    def num_candidates(self) -> int:
        """How many maps `candidates` stacks."""
        return 1 + len(self.min_sizes) + len(self.max_sizes) + self.dense

    def candidates(self, sparse: torch.Tensor) -> torch.Tensor:
        """The maps the quasi-dense map mixes: the points, their min- and max-pools, and the
        pull-push fill (with `dense`). Shapes: (B, 1, H, W) metres -> (B, num_candidates, H, W)
        metres, 0 where a map has no value."""
        maps = [sparse, valid_min_max_pools(sparse, self.min_sizes, self.max_sizes)]
        if self.dense:
            maps.append(pull_push(sparse, self.pull_push_confidence, self.pull_push_planes))
        return torch.cat(maps, dim=1)

    def forward(self, sparse: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, _, h, w = sparse.shape
        maps = self.candidates(sparse).reshape(b, -1, h * w)
        present = maps > 0
        inputs = torch.cat([maps / self.max_depth, present.to(maps.dtype)], dim=1)
        hidden = _pointwise(self.fuse[2], _pointwise(self.fuse[0], inputs).relu_()).relu_()
        # Absent maps are 0 and get a finite, hopeless logit: where no map is present the
        # softmax is uniform over zeros, so the quasi-dense map is 0 there without a NaN.
        logits = _pointwise(self.weights, hidden).masked_fill_(~present, _ABSENT_LOGIT)
        quasi_dense = (torch.softmax(logits, dim=1) * maps).sum(dim=1, keepdim=True)
        features = _pointwise(self.features, hidden).view(b, -1, h, w)
        return quasi_dense.view(b, 1, h, w), features


#: Softmax logit of an absent candidate map: exp of it minus any real logit is exactly 0 in float32.
_ABSENT_LOGIT = -1e30


def _pointwise(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """A 1x1 convolution as a matmul on flattened maps. The sparse-to-dense maps are built one
    channel at a time, so they come out channel-major; a convolution of a channels-last network
    first reorders them (21 of the module's 65 ms at 1216x352, 2 threads), a matmul reads them
    as they are (the module then takes 56 ms).

    Shapes: x (B, C_in, N) -> (B, C_out, N).
    """
    weight = conv.weight.reshape(1, conv.out_channels, -1).expand(x.shape[0], -1, -1)
    return torch.bmm(weight, x).add_(conv.bias[:, None])


def fill_from_coarser(depth: torch.Tensor, strides: tuple[int, ...] = (32, 64, 128, 256, 512)) -> torch.Tensor:
    """Fill empty pixels (0) with the mean valid depth of the finest block around them that
    holds any, over blocks of each stride (a cheap, exportable nearest-region fill).

    Pixels still empty after the coarsest stride stay 0 (no valid depth within its block).

    Shapes: (B, 1, H, W) metres -> (B, 1, H, W) metres.
    """
    valid = (depth > 0).to(depth.dtype)
    filled = depth
    for stride in strides:
        # The block mean is a ratio of two pools, so how ceil_mode divides edge blocks cancels.
        total = F.avg_pool2d(depth * valid, stride, stride, ceil_mode=True)
        count = F.avg_pool2d(valid, stride, stride, ceil_mode=True)
        mean = total / count.clamp(min=1e-12)
        mean = F.interpolate(mean, scale_factor=float(stride), mode="nearest")[..., : depth.shape[-2], : depth.shape[-1]]
        filled = torch.where(filled > 0, filled, mean)
    return filled
