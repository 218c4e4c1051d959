"""`ChadetConfig`: every architectural choice of the network, in one dataclass that builds it."""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Literal, get_args

from chadet_core.errors import UserInputError
from chadet_core.model.blocks import (
    EXCITE_PLACEMENTS,
    NORMALIZATIONS,
    ExcitePlacement,
    Normalization,
)
from chadet_core.model.decoder import (FULL_RESOLUTION_MERGES, STAGE_FUSES, UPSAMPLE_KINDS, FullResolutionMerge,
                                       StageFuse, UpsampleKind)
from chadet_core.model.positional import POSITION_TARGETS, PositionTarget

QuerySource = Literal["depth", "image"]
DepthInput = Literal["sparse_to_dense", "pull_push", "both"]
DEPTH_INPUTS = get_args(DepthInput)
#: Channels the depth encoder reads for each `depth_input`, given the sparse-to-dense module's maps.
DEPTH_INPUT_CHANNELS = {"sparse_to_dense": lambda maps: 1 + maps, "pull_push": lambda maps: 2,
                        "both": lambda maps: 3 + maps}
ResidualPrior = Literal["quasi_dense", "pull_push"]
RESIDUAL_PRIORS = get_args(ResidualPrior)
#: The encoder / normalisation variant of the model card's "more worlds" benchmark, as overrides
#: (`ChadetConfig.for_domain(domain, **INVERTED_RESIDUAL_GROUPNORM)`): MobileNetV2's inverted
#: residuals (x3) in the encoders, GroupNorm, and a 96-wide coarsest stage to stay at 1.13 M
#: parameters. Not a default: it overfits few worlds and its forward is 45 % slower.
INVERTED_RESIDUAL_GROUPNORM = {"normalization": "group", "encoder_expansion": 3, "channels": (16, 32, 64, 96)}
#: The network of the model card's "Session 10" benchmarks, as overrides: a dense stem, the 3D
#: positional encoding on the attention's keys, GroupNorm. Not a default yet: no shipped file
#: holds it, and on 36 training frames one initialisation of it overfit (model card).
STEM_KEYS_GROUPNORM = {"encoder_stem": True, "position_to": "keys", "normalization": "group"}
#: The candidate with X_depth fused into X_RGBD (`depth_in_rgbd`) and a 112-wide coarsest stage to
#: stay at 1.07 M parameters: the model card's "Session 13" network. Not a default either.
STEM_KEYS_GROUPNORM_DEPTH = {**STEM_KEYS_GROUPNORM, "depth_in_rgbd": True, "channels": (16, 32, 64, 112)}
#: That candidate with an 8-wide full-resolution level before the output head (1.07 M parameters):
#: the model card's "Session 15" network. Not a default: no shipped file holds it (one from-scratch
#: room run reached 147.1 mm against release 9's 121.0; "Session 16"), and its forward is 12-18 %
#: slower than the issue's baseline over four runs, at the 15 % bound.
STEM_KEYS_GROUPNORM_DEPTH_FULL = {**STEM_KEYS_GROUPNORM_DEPTH, "full_resolution_width": 8}
#: The model card's "Session 22" network: that candidate with BatchNorm and its heads correcting the
#: pull-push map, inverted-residual encoders (x4, squeeze-excite on the output), U-Net levels as the
#: decoder stages' fuse (the attention a residual branch on them), a 1x1 refinement of X_depth and
#: the depth encoder on [pull-push, sparse]: 1.19 M parameters. Not a default: on 192x256 rooms it
#: scored 76.9 mm where the same network without its attention branch scored 69.7.
INVERTED_RESIDUAL_UNET_LEVELS = {**STEM_KEYS_GROUPNORM_DEPTH_FULL, "normalization": "batch",
                                 "residual_prior": "pull_push", "encoder_expansion": 4, "encoder_excite": "output",
                                 "stage_fuse": "unet", "refine_kernel": 1, "depth_input": "pull_push"}
#: The model card's "Session 23" network: `INVERTED_RESIDUAL_UNET_LEVELS` with a U-Net's 2x2
#: transposed-conv upsampling and the attention branch ending in a BatchNorm whose scale starts at
#: zero (1.11 M parameters). On 192x256 rooms it scored 65.2 mm against the plain U-Net's 68.0.
UNET_LEVELS_ZERO_GAMMA = {**INVERTED_RESIDUAL_UNET_LEVELS, "upsample": "transposed", "attention_norm": True}
#: The model card's "Session 25" network: the "Session 23" network with the depth encoder reading
#: the sparse-to-dense module's maps beside [pull-push, sparse] (`depth_input="both"`), so the module
#: learns from the depth encoder's gradient and not only through the positional encoding.
#: 1.11 M parameters.
MODULE_MAPS_IN_DEPTH = {**UNET_LEVELS_ZERO_GAMMA, "depth_input": "both"}
#: What `ChadetConfig.for_domain` builds: the "Session 25" network whose output is a per-pixel
#: choice between its own depth and the points' local maps (`candidate_selection`; model card,
#: "Session 28"). 1.11 M parameters.
DEFAULT_NETWORK = {**MODULE_MAPS_IN_DEPTH, "candidate_selection": True}
#: The default network with the U-Net's compute at its finest levels: the stride-2 and stride-4
#: levels 1.5 times wider (24 and 48) and a 24-wide full-resolution level with a U-Net decoder
#: level's dense merge (model card, "Sessions 34 and 35"); the coarsest level 104 wide to stay
#: inside the issue's 1.25 M parameters (1.17 M). Not a default: its 1216x352 CPU forward takes
#: about twice the default's. On the street it gains on its prior as much as the plain U-Net of its
#: parameters does, which the default, inside the speed bound, does not.
WIDE_FINE_LEVELS = {**DEFAULT_NETWORK, "channels": (24, 48, 64, 104), "full_resolution_width": 24,
                    "full_resolution_merge": "dense"}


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
    """Hyper-parameters of CHADET. Defaults are the paper's best configuration (Table VI).

    Attributes:
        channels: encoder / decoder widths per stage, finest first (strides 2, 4, 8, 16).
        windows: attention window size (feature pixels) per stage, finest first.
        heads: attention heads per stage, finest first; each must divide its stage's width.
        qk_ratio, v_ratio: d_q = d_k = max(min_dim, d_c * qk_ratio), d_v likewise, with d_c the
            per-head width. The paper keeps them "significantly smaller than d_c".
        min_dim: floor of the reduced widths.
        encoder_blocks: extra stride-1 depthwise blocks per encoder stage after the strided one.
        encoder_expansion: 1 = the paper's encoder block (depthwise conv, pointwise conv,
            squeeze-excite); more = MobileNetV2's inverted residual, the depthwise conv and
            squeeze-excite on this many times the block's input channels (`InvertedResidual`).
        encoder_excite: where an inverted residual's squeeze-excite sits (`encoder_expansion` > 1):
            `hidden` (on the expanded channels, EfficientNet's order) or `output` (after the
            projection, the order of the paper's block), whose squeeze-excite is `encoder_expansion`
            squared times smaller: at x4 it took the candidate's encoders from 0.82 to 0.48 M
            parameters (`InvertedResidual`).
        encoder_stem: each encoder's first (stride-2) block is a dense 3x3 convolution, as
            MobileNet's and EfficientNet's stems are (`DepthwiseEncoder`): the paper's depthwise
            block there passes the whole input through 3 (RGB) or 9 (depth) ReLU'd maps. Not in
            the paper; with GroupNorm, on 384 room frames, it took the held-out RMSE from 101.3
            to 93.5 mm for 1 k parameters (model card, "Session 10").
        position_to: where each decoder stage adds the 3D positional encoding: `rgbd` (to
            X_RGBD, so it also reaches the values and the residual: the paper's wording and the
            shipped weights) or `keys` (the attention's key input only, as DETR does). See
            `DecoderStage`.
        depth_in_rgbd: each decoder stage's X_RGBD fuses X_depth too: conv3x3([X_RGB, Z_{k-1},
            X_depth]) instead of the paper's conv3x3([X_RGB, Z_{k-1}]) (`DecoderStage`). Not in
            the paper; with a 112-wide coarsest stage to stay at 1.07 M parameters
            (`STEM_KEYS_GROUPNORM_DEPTH`) it took the candidate's held-out RMSE on 384 room frames
            from 99.0 to 93.8 mm, and left the street's within the seeds' spread (model card,
            "Session 13").
        depth_in_skip: each upsample layer's encoder skip is X_RGB + X_depth of its level instead
            of X_RGB alone (`Upsample`; the paper says only "a residual connection from the
            encoder"). No new weights. With BatchNorm, `residual_prior="pull_push"` and the
            statistics recomputed after training (`chadet_core.training.precise_bn`), the
            candidate scored 74.7 and 79.8 mm on 192x256 rooms over two seeds, against 77.6 mm
            without it (seed 0): not shown to help (model card, "Session 19").
        stage_fuse: how each decoder stage builds X_RGBD: `conv` (the paper's 3x3 conv, then the
            residual refinement) or `unet` (two 3x3 conv-norm-ReLU, a U-Net decoder level; the
            coarsest stage reads no Z_{k-1}, which is zero there). See `DecoderStage`.
        upsample: the layer between decoder stages: `paper` (`Upsample`: the encoder skip added,
            a 3x3 transposed conv, squeeze-excite and 1x1 refinements) or `transposed` (a U-Net's
            2x2 transposed conv, no skip: `TransposedUpsample`; for the U-Net fuse, which reads
            X_RGB itself).
        attention_norm: each decoder stage's attention branch ends in a normalisation whose scale
            starts at zero (`CrossHierarchicalAttention`), so every stage starts as its fuse alone
            and the branch grows only as far as it helps. Not in the paper. On the U-Net fuse with
            the transposed upsample, 192x256 rooms: 65.2 mm with it, 74.5 mm with the attention
            between the fuse's convolutions and no such norm, 64.1 mm without the attention
            (model card, "Session 23").
        refine_kernel: the regular convolution's size in the decoder stages' residual refinement
            (`ResidualRefine`): 3 as in the paper, or 1 (the upsample layers' size), which takes
            the coarsest stage's refinement of X_depth from 113 k to 13 k weights at 112 wide.
        depth_input: what the depth encoder reads, all divided by `max_depth`: `sparse_to_dense`
            (the module's quasi-dense map and learned maps, as in the paper), `pull_push` (the
            pull-push interpolation and the sparse depth: the points themselves, exactly where
            they are), or `both` (all of them). With `pull_push` the module computes no learned
            maps (`sparse_to_dense_features`); its quasi-dense map still places the 3D positional
            encoding.
        query: which feature forms the query (`depth`: the paper's choice; `image`: its ablation).
        min_depth, max_depth: output range in metres.
        min_pool_sizes, max_pool_sizes: sparse-to-dense pooling kernels (KBNet's KITTI sizes).
        sparse_to_dense_channels: learned feature maps the sparse-to-dense module adds to the
            quasi-dense depth for the depth encoder.
        residual_to_quasi_dense: the depth heads' logits are added to the logit of the
            quasi-dense map (eq. 8 is unchanged; its input starts at the sparse-to-dense
            estimate instead of at a constant), so an untrained network already outputs the
            interpolated sparse depth and training learns the correction. Not in the paper: it
            makes unsupervised training converge within a CPU budget (see the model card).
        residual_prior: which map the heads' logits correct (with `residual_to_quasi_dense`):
            `quasi_dense`, the sparse-to-dense module's learned mixture (the shipped files), or
            `pull_push`, its fixed pull-push candidate, so the module's learned maps only feed the
            depth encoder and the positional encoding, as in the paper. On 192x256 rooms the
            learned mixture as the residual's base held the candidate's gain over the prior to
            +4.5 %; the pull-push took it to +11.4 % (model card, "Session 18").
        pull_push_confidence: > 0 adds a pull-push interpolation of the sparse depth to the
            sparse-to-dense module's candidate maps (`sparse_to_dense.pull_push`; the value is
            how far a coarse cell with few points is trusted). Not in the paper: it replaces the
            block-mean hole filling of the residual's starting map with a smooth interpolation
            that alone beats the classical baselines on the synthetic worlds (model card).
            0 = without it (weights written before this option).
        normalization: `batch` (BatchNorm after every convolution that feeds a ReLU, and before
            the attention; folded away at inference), `group` (GroupNorm: per sample, so a batch
            of 2-4 frames trains the network it evaluates; not folded) or `none`. Not in the
            paper, which names none: without it the coarse decoder stages and the depth encoder
            got gradients of 1e-10 (see `chadet_core.model.health` and the README's section on
            the network).
        drop_path: stochastic depth on the decoder stages' attention branches, in training only
            (timm's `drop_path_rate`: the rate grows linearly with depth, reaching this value at
            the last, finest stage; see `drop_path_rate`). Against the fine stages' heads
            fitting the training worlds: on held-out rooms, dropping them helped (model card).
        pull_push_planes: the pull-push carries least-squares planes instead of mean depths
            (first order): flat walls and floors between scattered points, but tilted planes
            extrapolate badly where no point is (above a LiDAR's top beam), so outdoors is off.
        full_resolution_width: > 0 adds a U-Net level of this width at the input's resolution
            before the output head (`FullResolutionLevel`); 0 = none, as in the paper, whose finest
            decoder stage works at stride 2. With 8 on `STEM_KEYS_GROUPNORM_DEPTH` it took the held-out
            RMSE on 384 room frames from 95.2 to 91.2 mm and the street's gain over the prior from
            +20.1 to +21.2 % (means of three initialisations; model card, "Session 15") for 3 k
            parameters.
        full_resolution_merge: how that level merges its features with the decoder's: one 1x1
            conv (`"pointwise"`) or two 3x3 convs (`"dense"`, a U-Net decoder level's merge).
        candidate_selection: the output is a per-pixel softmax choice between the network's depth
            and the sparse-to-dense module's local maps (the points, their min- and max-pools),
            weighted by a 3x3 convolution of the last decoder features (`CandidateSelection`).
            Not in the paper: at object boundaries beside the points, where the street network
            had gained nothing over its prior, the choice of the near or far side's points is
            one the image can make (model card, "Session 28").
    """

    channels: tuple[int, ...] = (16, 32, 64, 128)
    windows: tuple[int, ...] = (2, 2, 4, 4)
    heads: tuple[int, ...] = (2, 2, 4, 4)
    qk_ratio: float = 0.25
    v_ratio: float = 0.5
    min_dim: int = 4
    encoder_blocks: int = 1
    encoder_expansion: int = 1
    encoder_excite: ExcitePlacement = "hidden"
    encoder_stem: bool = False
    position_to: PositionTarget = "rgbd"
    depth_in_rgbd: bool = False
    depth_in_skip: bool = False
    stage_fuse: StageFuse = "conv"
    upsample: UpsampleKind = "paper"
    attention_norm: bool = False
    depth_input: DepthInput = "sparse_to_dense"
    refine_kernel: int = 3
    query: QuerySource = "depth"
    min_depth: float = 1.5
    max_depth: float = 100.0
    min_pool_sizes: tuple[int, ...] = (5, 7, 9, 11, 13)
    max_pool_sizes: tuple[int, ...] = (15, 17)
    sparse_to_dense_channels: int = 8
    residual_to_quasi_dense: bool = True
    residual_prior: ResidualPrior = "quasi_dense"
    pull_push_confidence: float = 4.0
    pull_push_planes: bool = False
    normalization: Normalization = "batch"
    drop_path: float = 0.0
    full_resolution_width: int = 0
    full_resolution_merge: FullResolutionMerge = "pointwise"
    candidate_selection: bool = False

    def __post_init__(self) -> None:
        n = len(self.channels)
        if not (len(self.windows) == len(self.heads) == n):
            raise UserInputError(f"channels, windows and heads need one entry per stage, got {n}, "
                             f"{len(self.windows)}, {len(self.heads)}")
        for c, h in zip(self.channels, self.heads):
            if c % h:
                raise UserInputError(f"{h} heads do not divide {c} channels")
        if self.query not in ("depth", "image"):
            raise UserInputError(f"query must be 'depth' or 'image', got {self.query!r}")
        if not 0 < self.min_depth < self.max_depth:
            raise UserInputError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if self.pull_push_confidence < 0:
            raise UserInputError(f"pull_push_confidence must be >= 0 (0 = off), got {self.pull_push_confidence}")
        if self.residual_prior not in RESIDUAL_PRIORS:
            raise UserInputError(f"residual_prior must be one of {', '.join(RESIDUAL_PRIORS)}, "
                                 f"got {self.residual_prior!r}")
        if self.residual_prior == "pull_push" and not (self.residual_to_quasi_dense and self.pull_push_confidence > 0):
            raise UserInputError("residual_prior='pull_push' needs residual_to_quasi_dense and "
                                 "pull_push_confidence > 0")
        if self.normalization not in NORMALIZATIONS:
            raise UserInputError(f"normalization must be one of {', '.join(NORMALIZATIONS)}, "
                                 f"got {self.normalization!r}")
        if self.position_to not in POSITION_TARGETS:
            raise UserInputError(f"position_to must be one of {', '.join(POSITION_TARGETS)}, got {self.position_to!r}")
        if self.encoder_expansion < 1:
            raise UserInputError(f"encoder_expansion must be >= 1, got {self.encoder_expansion}")
        if self.encoder_excite not in EXCITE_PLACEMENTS:
            raise UserInputError(f"encoder_excite must be one of {', '.join(EXCITE_PLACEMENTS)}, "
                                 f"got {self.encoder_excite!r}")
        if self.stage_fuse not in STAGE_FUSES:
            raise UserInputError(f"stage_fuse must be one of {', '.join(STAGE_FUSES)}, got {self.stage_fuse!r}")
        if self.upsample not in UPSAMPLE_KINDS:
            raise UserInputError(f"upsample must be one of {', '.join(UPSAMPLE_KINDS)}, got {self.upsample!r}")
        if self.upsample == "transposed" and self.depth_in_skip:
            raise UserInputError("depth_in_skip changes the upsample's encoder skip; upsample='transposed' adds none")
        if self.attention_norm and self.normalization == "none":
            raise UserInputError("attention_norm needs a normalization ('batch' or 'group'), got 'none'")
        if self.depth_input not in DEPTH_INPUTS:
            raise UserInputError(f"depth_input must be one of {', '.join(DEPTH_INPUTS)}, got {self.depth_input!r}")
        if self.depth_input != "sparse_to_dense" and self.pull_push_confidence <= 0:
            raise UserInputError(f"depth_input={self.depth_input!r} reads the pull-push map: needs "
                                 "pull_push_confidence > 0")
        if self.refine_kernel not in (1, 3):
            raise UserInputError(f"refine_kernel must be 1 or 3, got {self.refine_kernel}")
        if not 0.0 <= self.drop_path < 1.0:
            raise UserInputError(f"drop_path must be in [0, 1), got {self.drop_path}")
        if self.full_resolution_width < 0:
            raise UserInputError(f"full_resolution_width must be >= 0 (0 = none), got {self.full_resolution_width}")
        if self.full_resolution_merge not in FULL_RESOLUTION_MERGES:
            raise UserInputError(f"full_resolution_merge must be one of {', '.join(FULL_RESOLUTION_MERGES)}, "
                                 f"got {self.full_resolution_merge!r}")
        if any(k % 2 == 0 for k in self.min_pool_sizes + self.max_pool_sizes):
            raise UserInputError("sparse-to-dense pool sizes must be odd")

    @property
    def depth_input_channels(self) -> int:
        return DEPTH_INPUT_CHANNELS[self.depth_input](self.sparse_to_dense_channels)

    @property
    def sparse_to_dense_features(self) -> int:
        """Feature maps the sparse-to-dense module computes: none where the depth encoder reads
        none of them (`depth_input="pull_push"`), so that no weight in the network is dead."""
        return 0 if self.depth_input == "pull_push" else self.sparse_to_dense_channels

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
    def decoder_stages(self) -> tuple["DecoderStageSpec", ...]:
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
        (stage + 1) / stages, as timm spreads its rate over a network's depth. The finest
        stages, whose windows see the most training-world detail, are dropped most."""
        return self.drop_path * (stage + 1) / self.num_stages

    @property
    def for_inference(self) -> "ChadetConfig":
        """This network without its training-only settings (`drop_path`): what weights files store."""
        return replace(self, drop_path=0.0)

    def same_network(self, other: "ChadetConfig") -> bool:
        """Whether `other` builds the same weights (training-only settings aside)."""
        return self.for_inference == other.for_inference

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ChadetConfig":
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise UserInputError(f"unknown ChadetConfig fields: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    @classmethod
    def for_domain(cls, domain: Literal["outdoor", "indoor"], **overrides) -> "ChadetConfig":
        """KITTI-like outdoor or NYUv2/VOID-like indoor depth range and pooling (KBNet's sizes)."""
        presets = {
            "outdoor": dict(min_depth=1.5, max_depth=100.0, min_pool_sizes=(5, 7, 9, 11, 13), max_pool_sizes=(15, 17),
                            pull_push_confidence=4.0),
            # Scattered visual-odometry points on planar rooms: planes did best on the synthetic room.
            "indoor": dict(min_depth=0.1, max_depth=10.0, min_pool_sizes=(15, 17), max_pool_sizes=(23, 27, 29),
                           pull_push_confidence=8.0, pull_push_planes=True),
        }
        if domain not in presets:
            raise UserInputError(f"domain must be one of {sorted(presets)}, got {domain!r}")
        return cls(**{**presets[domain], **DEFAULT_NETWORK, **overrides})

    @classmethod
    def paper(cls, domain: Literal["outdoor", "indoor"], **overrides) -> "ChadetConfig":
        """The paper's network for `domain`: KBNet's sparse-to-dense pools alone (no pull-push),
        heads that predict eq. 8's logits directly (no residual to the quasi-dense map), the
        depthwise block as each encoder's first layer (no stem) and the 3D positional encoding
        added to X_RGBD, on the paper's decoder (`RELEASE9_NETWORK`). What the paper leaves open
        stays as in that network (normalisation, the attention's residual). Train it with the
        paper's losses and schedule (`TrainConfig.paper`)."""
        return cls.for_domain(domain, **{**RELEASE9_NETWORK, "pull_push_confidence": 0.0, "pull_push_planes": False,
                                         "residual_to_quasi_dense": False, "encoder_stem": False,
                                         "position_to": "rgbd", **overrides})


#: The overrides that give back the network of the release 8 and 9 files (before `DEFAULT_NETWORK`):
#: the paper's depthwise encoders and conv-fused decoder stages with BatchNorm, the heads correcting
#: the learned quasi-dense map. `ChadetConfig.for_domain(domain, **RELEASE9_NETWORK)`.
RELEASE9_NETWORK = {name: ChadetConfig.__dataclass_fields__[name].default for name in DEFAULT_NETWORK}
