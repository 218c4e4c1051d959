"""`ChadetConfig`: every architectural choice of the network, in one dataclass that builds it."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

from chadet_core.errors import UserInputError

Domain = Literal["outdoor", "indoor"]
QUERIES = ("depth", "image")

#: Depth range and sparse-to-dense settings per domain. Pools are KBNet's sizes for KITTI and for
#: VOID / NYUv2; indoors the pull-push carries planes, which fit the scattered visual-odometry
#: points on walls and floors (outdoors, tilted planes extrapolate badly above the LiDAR's top beam).
DOMAINS: dict[str, dict[str, Any]] = {
    "outdoor": dict(min_depth=1.5, max_depth=100.0, min_pool_sizes=(5, 7, 9, 11, 13), max_pool_sizes=(15, 17),
                    pull_push_confidence=4.0, pull_push_planes=False),
    "indoor": dict(min_depth=0.1, max_depth=10.0, min_pool_sizes=(15, 17), max_pool_sizes=(23, 27, 29),
                   pull_push_confidence=8.0, pull_push_planes=True),
}


@dataclass(frozen=True)
class DecoderStageSpec:
    """One decoder stage: its number in decoder order (0 = coarsest), the encoder level it
    reads (0 = finest), and that level's stride, window, heads and width."""

    index: int
    level: int
    stride: int
    window: int
    heads: int
    channels: int


@dataclass(frozen=True)
class ChadetConfig:
    """Hyper-parameters of CHADET. The defaults build the shipped outdoor network; the paper's
    widths, windows and heads are its best configuration (Table VI). `ChadetConfig.paper` is the
    paper-exact network; the README's "The network" lists where the shipped one departs from it.

    Attributes:
        channels: encoder / decoder widths per stage, finest first (strides 2, 4, 8, 16).
        windows: attention window size (feature pixels) per stage, finest first.
        heads: attention heads per stage, finest first; each must divide its stage's width.
        qk_ratio, v_ratio: d_q = d_k = max(min_dim, d_c * qk_ratio), d_v likewise, with d_c the
            per-head width. The paper keeps them "significantly smaller than d_c".
        min_dim: floor of the reduced widths.
        encoder_blocks: extra stride-1 depthwise blocks per encoder stage after the strided one.
        query: which feature forms the query (`depth`: the paper's choice; `image`: its ablation).
        min_depth, max_depth: output range in metres (eq. 8).
        min_pool_sizes, max_pool_sizes: sparse-to-dense pooling kernels.
        sparse_to_dense_channels: learned feature maps the sparse-to-dense module adds to the
            quasi-dense depth for the depth encoder.
        residual_to_quasi_dense: the depth heads' logits are added to the logit of the
            quasi-dense map (eq. 8 is unchanged; its input starts at the sparse-to-dense
            estimate instead of at a constant), so an untrained network already outputs the
            interpolated sparse depth and training learns the correction.
        pull_push_confidence: > 0 adds a pull-push interpolation of the sparse depth to the
            sparse-to-dense module's candidate maps (`sparse_to_dense.pull_push`; the value is
            how far a coarse cell with few points is trusted); 0 = KBNet's pools alone.
        pull_push_planes: the pull-push carries least-squares planes instead of mean depths.
        drop_path: stochastic depth on the decoder stages' attention branches, training only
            (timm's `drop_path_rate`, see `drop_path_rate`); weights files store 0.
    """

    channels: tuple[int, ...] = (16, 32, 64, 128)
    windows: tuple[int, ...] = (2, 2, 4, 4)
    heads: tuple[int, ...] = (2, 2, 4, 4)
    qk_ratio: float = 0.25
    v_ratio: float = 0.5
    min_dim: int = 4
    encoder_blocks: int = 1
    query: str = "depth"
    min_depth: float = 1.5
    max_depth: float = 100.0
    min_pool_sizes: tuple[int, ...] = (5, 7, 9, 11, 13)
    max_pool_sizes: tuple[int, ...] = (15, 17)
    sparse_to_dense_channels: int = 8
    residual_to_quasi_dense: bool = True
    pull_push_confidence: float = 4.0
    pull_push_planes: bool = False
    drop_path: float = 0.0

    def __post_init__(self) -> None:
        for rule, (holds, expected) in RULES.items():
            if not holds(self):
                raise UserInputError(f"ChadetConfig: {rule} must be {expected}, got {_value_of(self, rule)}")

    @property
    def num_stages(self) -> int:
        return len(self.channels)

    @property
    def strides(self) -> tuple[int, ...]:
        return tuple(2 ** (i + 1) for i in range(self.num_stages))

    @property
    def input_multiple(self) -> int:
        """Inputs are padded to a multiple of this (the coarsest stride)."""
        return self.strides[-1]

    @property
    def decoder_stages(self) -> tuple[DecoderStageSpec, ...]:
        """The decoder's stages in the order they run, coarsest first: `index` is the stage
        number used everywhere outside this config (`HeadAblation`, traces, the app's
        `stages/stage_<index>`), `level` the encoder level (0 = finest) it reads."""
        return tuple(DecoderStageSpec(index, level, self.strides[level], self.windows[level], self.heads[level],
                                      self.channels[level])
                     for index, level in enumerate(reversed(range(self.num_stages))))

    def head_dims(self, stage: int) -> tuple[int, int, int]:
        """(d_c, d_qk, d_v) of one head at `stage` (0 = finest)."""
        d_c = self.channels[stage] // self.heads[stage]
        return d_c, max(self.min_dim, round(d_c * self.qk_ratio)), max(self.min_dim, round(d_c * self.v_ratio))

    def drop_path_rate(self, stage: int) -> float:
        """Stochastic-depth rate of decoder stage `stage` (0 = coarsest): `drop_path` times
        (stage + 1) / stages, as timm spreads its rate over a network's depth."""
        return self.drop_path * (stage + 1) / self.num_stages

    @property
    def for_inference(self) -> ChadetConfig:
        """This network without its training-only settings (`drop_path`): what weights files store."""
        return replace(self, drop_path=0.0)

    def same_network(self, other: ChadetConfig) -> bool:
        """Whether `other` builds the same weights (training-only settings aside)."""
        return self.for_inference == other.for_inference

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ChadetConfig:
        """The config of a complete dict (`to_dict`): every field, none unknown. Nothing is filled
        from the defaults, so a stored network never changes when a default does."""
        names = {f.name for f in fields(cls)}
        unknown, missing = sorted(set(d) - names), sorted(names - set(d))
        if unknown or missing:
            raise UserInputError("ChadetConfig: " + "; ".join(
                part for part in (f"unknown fields {unknown}" if unknown else "",
                                  f"missing fields {missing}" if missing else "") if part))
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    @classmethod
    def for_domain(cls, domain: Domain, **overrides: Any) -> ChadetConfig:
        """The shipped network for an outdoor (KITTI-like) or indoor (NYUv2 / VOID-like) domain."""
        if domain not in DOMAINS:
            raise UserInputError(f"domain must be one of {', '.join(DOMAINS)}, got {domain!r}")
        return cls(**{**DOMAINS[domain], **overrides})

    @classmethod
    def paper(cls, domain: Domain, **overrides: Any) -> ChadetConfig:
        """The paper's network for `domain`: KBNet's sparse-to-dense pools alone (no pull-push)
        and heads that predict eq. 8's logits directly (no residual to the quasi-dense map).
        What the paper leaves open (normalisation, the attention's residual) is as shipped.
        Train it with the paper's losses and schedule (`TrainConfig.paper`)."""
        return cls.for_domain(domain, **{"pull_push_confidence": 0.0, "pull_push_planes": False,
                                         "residual_to_quasi_dense": False, **overrides})


def _value_of(config: ChadetConfig, rule: str) -> Any:
    name = rule.split(" ", 1)[0]
    return getattr(config, name) if hasattr(config, name) else config


def _positive_ints(values: tuple[int, ...]) -> bool:
    return len(values) > 0 and all(isinstance(v, int) and v > 0 for v in values)


#: What a valid config is: one rule per line, (check, what was expected). A rule named after a
#: field reports that field's value.
RULES: dict[str, tuple[Callable[[ChadetConfig], bool], str]] = {
    "channels": (lambda c: _positive_ints(c.channels), "positive integers, finest first"),
    "windows": (lambda c: _positive_ints(c.windows) and len(c.windows) == len(c.channels),
                "one positive window per stage"),
    "heads": (lambda c: _positive_ints(c.heads) and len(c.heads) == len(c.channels)
              and all(ch % h == 0 for ch, h in zip(c.channels, c.heads)),
              "one head count per stage, each dividing its stage's channels"),
    "qk_ratio": (lambda c: 0 < c.qk_ratio <= 1, "in (0, 1]"),
    "v_ratio": (lambda c: 0 < c.v_ratio <= 1, "in (0, 1]"),
    "min_dim": (lambda c: c.min_dim >= 1, ">= 1"),
    "encoder_blocks": (lambda c: c.encoder_blocks >= 0, ">= 0"),
    "query": (lambda c: c.query in QUERIES, f"one of {', '.join(QUERIES)}"),
    "min_depth": (lambda c: 0 < c.min_depth < c.max_depth, "> 0 and below max_depth"),
    "min_pool_sizes": (lambda c: _positive_ints(c.min_pool_sizes) and all(k % 2 for k in c.min_pool_sizes),
                       "odd positive kernel sizes"),
    "max_pool_sizes": (lambda c: _positive_ints(c.max_pool_sizes) and all(k % 2 for k in c.max_pool_sizes),
                       "odd positive kernel sizes"),
    "sparse_to_dense_channels": (lambda c: c.sparse_to_dense_channels >= 1, ">= 1"),
    "pull_push_confidence": (lambda c: c.pull_push_confidence >= 0, ">= 0 (0 = no pull-push)"),
    "drop_path": (lambda c: 0.0 <= c.drop_path < 1.0, "in [0, 1)"),
}
