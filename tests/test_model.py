"""CHADET network: shapes, range, gradients, attention semantics, knock-outs, bad input."""
from __future__ import annotations

import pytest
import torch

from chadet_core.errors import UserInputError
from chadet_core.geometry.camera import scale_intrinsics
from chadet_core.model import Chadet, ChadetConfig, HeadAblation
from chadet_core.model.config import RELEASE9_NETWORK
from chadet_core.model.positional import feature_points
from chadet_core.model.windows import partition, reverse

torch.manual_seed(0)


def make_inputs(h: int, w: int, b: int = 1, density: float = 0.05, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(b, 3, h, w, generator=g)
    mask = torch.rand(b, 1, h, w, generator=g) < density
    sparse = mask * (2.0 + 60.0 * torch.rand(b, 1, h, w, generator=g))
    K = torch.tensor([[0.6 * w, 0.0, w / 2 - 0.5], [0.0, 0.6 * w, h / 2 - 0.5], [0.0, 0.0, 1.0]]).expand(b, 3, 3)
    return image, sparse, K.clone()


@pytest.fixture(scope="module")
def model(untrained_chadet) -> Chadet:
    return untrained_chadet()


@pytest.mark.parametrize("h,w", [(352, 1216), (480, 640), (311, 577)])
def test_shape_and_range(model, h, w):
    cfg = model.config
    with torch.no_grad():
        depth = model(*make_inputs(h, w))
    assert depth.shape == (1, 1, h, w)
    assert torch.isfinite(depth).all()
    assert depth.min() > cfg.min_depth and depth.max() < cfg.max_depth


def test_output_range_is_exact_at_the_sigmoid_limits():
    from chadet_core.model import sigmoid_to_depth
    logits = torch.tensor([-50.0, 0.0, 50.0])
    d = sigmoid_to_depth(logits, 1.5, 100.0)
    assert d[0] == pytest.approx(100.0, rel=1e-4) and d[2] == pytest.approx(1.5, rel=1e-4)
    assert 1.5 < d[1] < 100.0


def test_default_parameter_count_matches_paper(model):
    n = sum(p.numel() for p in model.parameters())
    assert 1.0e6 <= n <= 1.25e6, n


def test_every_parameter_gets_a_gradient():
    # The network as built (heads included): zero-initialised heads once left the decoder with
    # no gradient at all.
    torch.manual_seed(1)
    net = Chadet().train()
    image, sparse, K = make_inputs(64, 96, b=2, density=0.2)
    out = net.forward_intermediates(image, sparse, K)
    (out.depth.mean() + sum(s.mean() for s in out.stage_depths)).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not missing, missing
    # The final output alone reaches everything except the per-stage depth heads.
    net.zero_grad(set_to_none=True)
    net(image, sparse, K).mean().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert missing and all(n.startswith("stage_heads.") for n in missing), missing


def test_inspect_matches_forward_and_attention_rows_sum_to_one(model):
    # 311 x 577 pads the coarse stages' windows, so padded keys must get zero weight.
    image, sparse, K = make_inputs(311, 577)
    with torch.no_grad():
        plain = model(image, sparse, K)
    trace = model.inspect(image, sparse, K)
    torch.testing.assert_close(trace.depth, plain, rtol=1e-4, atol=1e-4)
    assert len(trace.stages) == 4 and [s.stride for s in trace.stages] == [16, 8, 4, 2]
    for stage, heads in zip(trace.stages, (4, 4, 2, 2)):
        assert len(stage.heads) == heads
        h, w = stage.size
        for head in stage.heads:
            att = head.attention
            n = stage.window ** 2
            assert att.shape[-2:] == (n, n)
            assert att.shape[1] * stage.window >= h and att.shape[2] * stage.window >= w
            torch.testing.assert_close(att.sum(-1), torch.ones_like(att.sum(-1)))
            assert head.output.shape[-2:] == (h, w)
        assert stage.depth.shape == (1, 1, 311, 577)
    # The coarsest stage (20 x 37 features, window 4) pads one row: its keys get no weight.
    coarse = trace.stages[0]
    assert coarse.size == (20, 37)
    last_col = coarse.heads[0].attention[:, :, -1]          # windows in the last window column
    key_cols = torch.arange(16) % 4                           # column of each key in its window
    padded_keys = key_cols >= 37 - 9 * 4                      # 37 = 9 * 4 + 1: only column 0 is real
    assert last_col[..., padded_keys].abs().max() == 0
    assert trace.quasi_dense.shape == (1, 1, 311, 577)


def test_knockouts_change_the_output(model):
    image, sparse, K = make_inputs(96, 128)
    with torch.no_grad():
        base = model(image, sparse, K)
        dropped = model(image, sparse, K, HeadAblation(dropped=frozenset({(3, 1)})))
        cut = model(image, sparse, K, HeadAblation(hierarchical=False))
    assert (base - dropped).abs().max() > 1e-4
    assert (base - cut).abs().max() > 1e-4
    # A coarse-stage knock-out shows at that stage's own depth estimate.
    full = model.inspect(image, sparse, K)
    trace = model.inspect(image, sparse, K, HeadAblation(dropped=frozenset({(0, 1)})))
    assert (full.stages[0].depth - trace.stages[0].depth).abs().max() > 1e-4
    assert trace.stages[0].heads[1].output.abs().max() == 0
    assert trace.stages[0].heads[0].output.abs().max() > 0


def test_image_query_ablation_builds_and_runs(untrained_chadet):
    net = untrained_chadet(ChadetConfig(query="image"))
    with torch.no_grad():
        depth = net(*make_inputs(64, 64))
    assert depth.shape == (1, 1, 64, 64) and torch.isfinite(depth).all()


def test_eval_is_deterministic(model):
    inputs = make_inputs(128, 160)
    with torch.no_grad():
        assert torch.equal(model(*inputs), model(*inputs))


def test_empty_sparse_map_is_handled(model):
    image, sparse, K = make_inputs(64, 96)
    with torch.no_grad():
        depth = model(image, torch.zeros_like(sparse), K)
        trace = model.inspect(image, torch.zeros_like(sparse), K)
    assert torch.isfinite(depth).all()
    assert trace.quasi_dense.abs().max() == 0


def test_sparse_to_dense_stays_within_observed_depths(model):
    image, sparse, K = make_inputs(64, 96, density=0.02)
    trace = model.inspect(image, sparse, K)
    qd = trace.quasi_dense
    valid = sparse[sparse > 0]
    assert qd.max() <= valid.max() + 1e-4
    assert qd[qd > 0].min() >= valid.min() - 1e-4
    assert (qd[sparse > 0] > 0).all()


@pytest.mark.parametrize("stride", [1, 2, 4, 8, 16])
def test_positional_encoding_of_a_plane(stride):
    h, w, z = 64, 96, 7.5
    K = torch.tensor([[[80.0, 0.0, 47.3], [0.0, 75.0, 30.1], [0.0, 0.0, 1.0]]])
    xyz = feature_points(torch.full((1, 1, h, w), z), K, stride)
    assert xyz.shape == (1, 3, h // stride, w // stride)
    # Feature pixel (u, v) covers input pixels [u*s, (u+1)*s): its centre is u*s + (s-1)/2.
    u = torch.arange(w // stride) * stride + (stride - 1) / 2
    v = torch.arange(h // stride) * stride + (stride - 1) / 2
    torch.testing.assert_close(xyz[0, 0, 0], (u - 47.3) / 80.0 * z)
    torch.testing.assert_close(xyz[0, 1, :, 0], (v - 30.1) / 75.0 * z)
    torch.testing.assert_close(xyz[0, 2], torch.full_like(xyz[0, 2], z))


def test_scale_intrinsics_keeps_pixel_centres():
    K = torch.tensor([[[100.0, 0.0, 63.5], [0.0, 100.0, 31.5], [0.0, 0.0, 1.0]]])  # centre of 128x64
    half = scale_intrinsics(K, 0.5, 0.5)
    assert half[0, 0, 2] == pytest.approx(31.5) and half[0, 1, 2] == pytest.approx(15.5)  # centre of 64x32


def test_window_partition_round_trip():
    x = torch.arange(2 * 3 * 8 * 12, dtype=torch.float32).reshape(2, 3, 8, 12)
    tokens = partition(x, 4)
    assert tokens.shape == (2 * 2 * 3, 16, 3)
    assert torch.equal(tokens[1, :4, 0], x[0, 0, 0, 4:8])     # second window, first row
    assert torch.equal(reverse(tokens, 4, 2, 8, 12), x)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda i, s, k: (i[:, :2], s, k), "image must be"),
        (lambda i, s, k: (i, s[..., :-1], k), "does not match"),
        (lambda i, s, k: (i, s, k[:, :2]), "K must be"),
        (lambda i, s, k: (i, s - 100, k), "negative"),
        (lambda i, s, k: (i, s * float("nan"), k), "NaN"),
        (lambda i, s, k: (i * 255, s, k), "divide uint8"),
        (lambda i, s, k: (i[0], s, k), "image must be"),
        (lambda i, s, k: (i, s.long(), k), "floating-point"),
    ],
)
def test_bad_input_raises_a_clear_value_error(model, mutate, message):
    image, sparse, K = make_inputs(32, 32)
    with pytest.raises(ValueError, match=message):
        model(*mutate(image, sparse, K))


def test_config_round_trip_and_validation():
    cfg = ChadetConfig.for_domain("indoor", heads=(1, 2, 4, 8))
    assert ChadetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="divide"):
        ChadetConfig(heads=(3, 2, 4, 4))
    with pytest.raises(ValueError, match="unknown"):
        ChadetConfig.from_dict({"chanels": [1]})


def test_valid_min_max_pools_match_a_brute_force_reference():
    from chadet_core.model.sparse_to_dense import valid_min_max_pools

    g = torch.Generator().manual_seed(3)
    sparse = (torch.rand(1, 1, 23, 31, generator=g) < 0.08) * (1 + 9 * torch.rand(1, 1, 23, 31, generator=g))
    pools = valid_min_max_pools(sparse, (3, 7), (5, 9))
    for channel, (size, reduce) in enumerate([(3, min), (7, min), (5, max), (9, max)]):
        r = size // 2
        for v in range(23):
            for u in range(31):
                window = sparse[0, 0, max(0, v - r):v + r + 1, max(0, u - r):u + r + 1]
                values = window[window > 0]
                expected = reduce(values.tolist()) if values.numel() else 0.0
                assert pools[0, channel, v, u].item() == pytest.approx(expected), (size, v, u)


def test_residual_prior_pull_push_corrects_the_interpolation_not_the_learned_mixture():
    from chadet_core.model.sparse_to_dense import pull_push

    torch.manual_seed(0)
    # Without the candidate selection, which would move the output off its prior by its 2 % start.
    net = Chadet(ChadetConfig.for_domain("indoor", residual_prior="pull_push", candidate_selection=False)).eval()
    for head in [net.output_head, *net.stage_heads]:
        torch.nn.init.zeros_(head.weight)
        torch.nn.init.zeros_(head.bias)
    with torch.no_grad():   # a mixture that gives the pools most of the weight: far from the pull-push
        net.sparse_to_dense.weights.bias.copy_(torch.arange(net.sparse_to_dense.weights.out_channels) * -1.0)
    image, _, K = make_inputs(64, 80)
    sparse = torch.zeros(1, 1, 64, 80)
    sparse[0, 0, ::7, ::9] = torch.linspace(0.5, 8.0, sparse[0, 0, ::7, ::9].numel()).view(10, 9)
    with torch.no_grad():
        depth = net(image, sparse, K)
        quasi_dense, _ = net.sparse_to_dense(sparse)
        interpolation = pull_push(sparse, net.config.pull_push_confidence, net.config.pull_push_planes)
    assert torch.allclose(depth, interpolation, rtol=1e-3)
    assert not torch.allclose(depth, quasi_dense, rtol=1e-2)
    with pytest.raises(UserInputError, match="residual_prior"):
        ChadetConfig.for_domain("outdoor", residual_prior="pull_push", pull_push_confidence=0.0)
    with pytest.raises(UserInputError, match="residual_prior"):
        ChadetConfig(residual_prior="nearest")


@pytest.mark.parametrize("depth_in_skip", [False, True])
def test_each_upsample_skip_is_the_rgb_feature_or_with_depth_in_skip_both(depth_in_skip):
    torch.manual_seed(0)
    net = Chadet(ChadetConfig(depth_in_skip=depth_in_skip)).eval()
    seen = {}
    net.rgb_encoder.register_forward_hook(lambda m, i, out: seen.update(rgb=out))
    net.depth_encoder.register_forward_hook(lambda m, i, out: seen.update(depth=out))
    skips = []
    for upsample in net.upsamples:
        upsample.register_forward_pre_hook(lambda m, args: skips.append(args[1]))
    with torch.no_grad():
        net(*make_inputs(64, 96))
    for spec, skip in zip(net.config.decoder_stages, skips, strict=True):
        expected = seen["rgb"][spec.level] + (seen["depth"][spec.level] if depth_in_skip else 0)
        torch.testing.assert_close(skip, expected)
    # No weights of its own: a file of either network loads into the other.
    Chadet(ChadetConfig(depth_in_skip=not depth_in_skip)).load_state_dict(net.state_dict())


@pytest.mark.parametrize("pull_push_confidence", [2.0, 0.0])
def test_untrained_network_outputs_about_the_filled_quasi_dense_map(pull_push_confidence):
    from chadet_core.model.chadet import depth_to_logit, sigmoid_to_depth
    from chadet_core.model.sparse_to_dense import fill_from_coarser

    assert sigmoid_to_depth(torch.tensor(depth_to_logit(12.0, 1.5, 100.0)), 1.5, 100.0).item() == pytest.approx(12.0)
    torch.manual_seed(0)
    net = Chadet(ChadetConfig.for_domain("indoor", **RELEASE9_NETWORK, pull_push_confidence=pull_push_confidence)).eval()
    image, _, K = make_inputs(96, 96)
    sparse = torch.zeros(1, 1, 96, 96)
    sparse[0, 0, 2, 3], sparse[0, 0, 8, 5], sparse[0, 0, 4, 9] = 1.5, 3.0, 6.0   # far corner: no point near
    with torch.no_grad():
        depth = net(image, sparse, K)
        quasi_dense, _ = net.sparse_to_dense(sparse)
    if pull_push_confidence:
        expected = quasi_dense    # the interpolation reaches every pixel
    else:
        assert (quasi_dense == 0).any()     # the pools do not reach the far corner ...
        expected = fill_from_coarser(quasi_dense)   # ... the block means do
    assert (expected > 0).all()
    # The heads start small, not zero (so that the decoder learns): close to the map, not equal.
    relative = (depth / expected - 1).abs()
    assert relative.median() < 0.02 and relative.max() < 0.2
    with torch.no_grad():
        empty = net(image, torch.zeros_like(sparse), K)
    assert ((empty - 1.0).abs() < 0.2).all()           # sqrt(0.1 * 10) m


def test_pull_push_keeps_the_points_and_interpolates_between_them():
    from chadet_core.model.sparse_to_dense import pull_push

    sparse = torch.zeros(1, 1, 40, 70)
    sparse[0, 0, 20, 10], sparse[0, 0, 20, 60] = 2.0, 8.0
    filled = pull_push(sparse, confidence=4.0)
    assert filled[0, 0, 20, 10] == 2.0 and filled[0, 0, 20, 60] == 8.0
    assert (filled >= 2.0 - 1e-5).all() and (filled <= 8.0 + 1e-5).all()   # a weighted mean of the points
    row = filled[0, 0, 20, 10:61]
    assert row[2] < 4.0 < 6.0 < row[-3]            # near each point, its own depth dominates
    assert (row[1:] - row[:-1] >= -1e-4).all()     # and depth rises monotonically between them
    one = torch.zeros(1, 1, 33, 47)
    one[0, 0, 30, 1] = 5.0
    assert torch.allclose(pull_push(one, confidence=2.0), torch.full_like(one, 5.0))
    assert (pull_push(torch.zeros(1, 1, 8, 8), confidence=2.0) == 0).all()


def test_pull_push_planes_keep_a_tilted_plane_flatter_than_means():
    from chadet_core.model.sparse_to_dense import pull_push

    v, u = torch.meshgrid(torch.arange(64.0), torch.arange(96.0), indexing="ij")
    plane = 2.0 + 0.03 * u + 0.05 * v
    g = torch.Generator().manual_seed(0)
    sparse = torch.where(torch.rand(64, 96, generator=g) < 0.03, plane, torch.zeros_like(plane))[None, None]
    errors = {planes: (pull_push(sparse, 8.0, planes)[0, 0] - plane).abs()[8:-8, 8:-8].mean() for planes in (False, True)}
    assert errors[True] < 0.7 * errors[False]
    # Points on one row (a LiDAR beam) constrain no tilt across it: the ridge keeps it flat.
    beam = torch.zeros(1, 1, 32, 64)
    beam[0, 0, 16, ::3] = 10.0
    assert torch.allclose(pull_push(beam, 8.0, planes=True), torch.full_like(beam, 10.0))


@pytest.mark.filterwarnings("ignore::FutureWarning")   # the exporter's own deprecations
def test_pull_push_planes_export_to_onnx(tmp_path):
    import onnxruntime

    from chadet_core.model.sparse_to_dense import pull_push

    class Fill(torch.nn.Module):
        def forward(self, sparse):
            return pull_push(sparse, 8.0, planes=True)

    _, sparse, _ = make_inputs(40, 72, density=0.05)
    dim = torch.export.Dim.DYNAMIC
    program = torch.onnx.export(Fill().eval(), (sparse,), dynamo=True, dynamic_shapes={"sparse": {2: dim, 3: dim}})
    program.save(str(tmp_path / "fill.onnx"))
    session = onnxruntime.InferenceSession(str(tmp_path / "fill.onnx"), providers=["CPUExecutionProvider"])
    _, other, _ = make_inputs(52, 90, density=0.05, seed=1)      # another size than the traced one
    other = other / 10.0                                          # indoor depths: 0.2-6.2 m
    (result,) = session.run(None, {session.get_inputs()[0].name: other.numpy()})
    # Both runtimes are float32: the plane solves round to ~5e-5 of the depth (0.3 mm here against float64).
    assert abs(result - pull_push(other, 8.0, planes=True).numpy()).max() < 5e-4


def test_the_quasi_dense_map_is_zero_where_no_window_holds_a_point_and_its_gradient_is_finite():
    # Without pull-push, pixels beyond every pool's reach have no candidate map: they must come
    # out exactly 0 (then filled from coarser blocks), not NaN, in the output and in the gradient.
    torch.manual_seed(0)
    module = Chadet(ChadetConfig.for_domain("indoor", **RELEASE9_NETWORK, pull_push_confidence=0.0)).sparse_to_dense
    sparse = torch.zeros(1, 1, 96, 96)
    sparse[0, 0, 2, 3], sparse[0, 0, 8, 5] = 1.5, 3.0
    quasi_dense, features = module(sparse)
    reach = max(module.min_sizes + module.max_sizes) // 2
    assert (quasi_dense[..., 8 + reach + 1:, :] == 0).all() and (quasi_dense[..., :, 5 + reach + 1:] == 0).all()
    covered = quasi_dense[quasi_dense > 0]
    assert covered.numel() > 0 and covered.min() >= 1.5 and covered.max() <= 3.0
    (quasi_dense.sum() + features.sum()).backward()
    assert all(torch.isfinite(p.grad).all() for p in module.parameters())


def test_the_untrained_sparse_to_dense_starts_near_the_pull_push_map():
    from chadet_core.model.sparse_to_dense import pull_push

    torch.manual_seed(0)
    net = Chadet(ChadetConfig.for_domain("outdoor"))
    _, sparse, _ = make_inputs(64, 96, density=0.05)
    with torch.no_grad():
        quasi_dense, _ = net.sparse_to_dense(sparse)
    interpolated = pull_push(sparse, net.config.pull_push_confidence)
    assert ((quasi_dense - interpolated).abs() / interpolated).median() < 0.1


def test_without_the_residual_the_untrained_depth_is_the_geometric_mean_of_the_range():
    torch.manual_seed(0)
    net = Chadet(ChadetConfig.for_domain("indoor", **RELEASE9_NETWORK, residual_to_quasi_dense=False)).eval()
    with torch.no_grad():
        depth = net(*make_inputs(64, 64))
    assert 0.3 < depth.median().item() < 3.0   # sqrt(0.1 * 10) = 1 m


def test_fill_from_coarser_takes_the_finest_block_mean_that_exists():
    from chadet_core.model.sparse_to_dense import fill_from_coarser

    depth = torch.zeros(1, 1, 64, 100)
    depth[0, 0, 3, 5], depth[0, 0, 10, 20] = 2.0, 4.0     # both in the first 32-block
    depth[0, 0, 40, 90] = 9.0                              # alone in its 32-block (a clipped edge block)
    filled = fill_from_coarser(depth, strides=(32, 64))
    assert filled[0, 0, 3, 5] == 2.0 and filled[0, 0, 10, 20] == 4.0 and filled[0, 0, 40, 90] == 9.0
    assert filled[0, 0, 0, 0] == pytest.approx(3.0)        # mean of its 32-block
    assert filled[0, 0, 63, 99] == pytest.approx(9.0)
    assert filled[0, 0, 50, 10] == pytest.approx(3.0)      # empty 32-block -> its 64-block holds 2 and 4
    assert (fill_from_coarser(torch.zeros(1, 1, 8, 8)) == 0).all()


def test_the_predictors_channels_last_layout_changes_no_result(untrained_chadet, make_frames):
    import copy

    from chadet_core.inference.predictor import Predictor, frame_tensors

    net = untrained_chadet()
    reference = copy.deepcopy(net)
    frame = make_frames(1, height=72, width=136)[0]
    predictor = Predictor(net, "chadet", inspect=True)
    assert predictor.model.output_head.weight.is_contiguous(memory_format=torch.channels_last)
    image, sparse, K = frame_tensors(frame)
    assert image.is_contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        expected = reference(image.contiguous(), sparse.contiguous(), K)[0, 0].numpy()
    prediction = predictor.predict(frame)
    # Float rounding only: GroupNorm sums in another order per layout (2e-5 of the depth measured).
    assert (abs(prediction.depth - expected) / expected).max() < 1e-4
    plain = Predictor(copy.deepcopy(reference), "chadet").predict(frame)
    assert (abs(plain.depth - expected) / expected).max() < 1e-4


def test_the_predictor_leaves_the_callers_network_as_it_was(make_frames):
    # train --rerun validates the model being trained through a Predictor at every checkpoint.
    from chadet_core.inference.predictor import Predictor

    net = Chadet().train()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    Predictor(net, "chadet").predict(make_frames(1, height=32, width=48)[0])
    assert net.training
    assert net.output_head.weight.is_contiguous() and not net.output_head.weight.is_contiguous(memory_format=torch.channels_last)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())   # BatchNorm statistics too


def test_forward_intermediates_gives_the_forward_and_each_stage_in_decoder_order():
    torch.manual_seed(0)
    net = Chadet().eval()
    image, sparse, K = make_inputs(64, 96, b=1, density=0.1)
    with torch.no_grad():
        out = net.forward_intermediates(image, sparse, K, trace=True)
        plain = net(image, sparse, K)
    torch.testing.assert_close(out.depth, plain)
    specs = net.config.decoder_stages
    assert [s.index for s in specs] == [0, 1, 2, 3] and [s.stride for s in specs] == [16, 8, 4, 2]
    assert [tuple(d.shape[-2:]) for d in out.stage_depths] == [(64 // s.stride, 96 // s.stride) for s in specs]
    assert [t.stride for t in out.trace.stages] == [s.stride for s in specs]
    assert [len(t.heads) for t in out.trace.stages] == [s.heads for s in specs]
    # Nothing extra is computed unless asked.
    lean = net.forward_intermediates(image, sparse, K, stage_depths=False)
    assert lean.stage_depths == [] and lean.trace is None


def test_drop_path_drops_whole_samples_in_training_only_and_keeps_the_mean():
    from chadet_core.model.blocks import DropPath

    torch.manual_seed(0)
    drop = DropPath(0.25)
    x = torch.ones(4000, 3, 2, 2)
    y = drop.train()(x)
    per_sample = y.flatten(1)
    kept = per_sample[:, 0] > 0
    assert torch.all(per_sample[kept] == 1 / 0.75) and torch.all(per_sample[~kept] == 0)
    assert abs(float(kept.float().mean()) - 0.75) < 0.03
    assert torch.equal(drop.eval()(x), x)


def test_drop_path_is_a_training_setting_the_weights_do_not_depend_on():
    regular, dropping = ChadetConfig(), ChadetConfig(drop_path=0.2)
    assert regular.same_network(dropping) and not regular.same_network(ChadetConfig(channels=(16, 32, 64, 64)))
    torch.manual_seed(0)
    a = Chadet(regular)
    b = Chadet(dropping)
    b.load_state_dict(a.state_dict())
    image, sparse, K = torch.rand(1, 3, 32, 64), torch.zeros(1, 1, 32, 64), torch.eye(3)
    sparse[..., ::4, ::4] = 5.0
    torch.testing.assert_close(a.eval()(image, sparse, K), b.eval()(image, sparse, K))
    assert dropping.for_inference == regular
    # timm's rule: the rate grows linearly over the decoder, the finest stage dropped most.
    assert [stage.drop_path.rate for stage in b.stages] == pytest.approx([0.05, 0.1, 0.15, 0.2])
    with pytest.raises(ValueError, match="drop_path"):
        ChadetConfig(drop_path=1.0)


def test_group_normalisation_makes_each_samples_output_independent_of_its_batch():
    # BatchNorm in training mixes the frames of a batch (the eval-mode network then differs from
    # the trained one); GroupNorm normalises each frame on its own.
    image, sparse, K = make_inputs(64, 96, b=3, density=0.2, seed=3)
    outputs = {}
    for norm in ("batch", "group"):
        torch.manual_seed(0)
        net = Chadet(ChadetConfig(normalization=norm)).train()
        with torch.no_grad():
            net.output_head.weight.normal_(std=0.1)      # a visible correction
            with_b = net(image[[0, 1]], sparse[[0, 1]], K[[0, 1]])[0]
            with_c = net(image[[0, 2]], sparse[[0, 2]], K[[0, 2]])[0]
        outputs[norm] = float((with_b - with_c).abs().max())
    assert outputs["group"] < 1e-4 < outputs["batch"], outputs


def test_inverted_residual_encoder_builds_within_the_parameter_budget(make_frames):
    from chadet_core.inference.predictor import Predictor, frame_tensors
    from chadet_core.model.blocks import InvertedResidual
    from chadet_core.model.config import INVERTED_RESIDUAL_GROUPNORM

    config = ChadetConfig.for_domain("indoor", **{**RELEASE9_NETWORK, **INVERTED_RESIDUAL_GROUPNORM})
    torch.manual_seed(0)
    net = Chadet(config)
    blocks = [m for m in net.rgb_encoder.modules() if isinstance(m, InvertedResidual)]
    assert len(blocks) == 2 * config.num_stages
    assert [b.residual for b in blocks] == [False, True] * config.num_stages
    assert blocks[1].depthwise[0].out_channels == 3 * config.channels[0]        # the widened depthwise conv
    assert 1.0e6 <= sum(p.numel() for p in net.parameters()) <= 1.25e6
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    frame = make_frames(1, height=72, width=136)[0]
    with torch.no_grad():
        expected = net.eval()(*frame_tensors(frame))[0, 0].numpy()
    assert abs(Predictor(net, "chadet").predict(frame).depth - expected).max() < 1e-3
    with pytest.raises(ValueError, match="encoder_expansion"):
        ChadetConfig(encoder_expansion=0)
    with pytest.raises(ValueError, match="normalization"):
        ChadetConfig(normalization="layer")


def test_a_stem_makes_each_encoders_first_layer_a_dense_conv_and_the_paper_keeps_its_depthwise_block():
    from chadet_core.model.blocks import ConvNormAct, DepthwiseBlock
    from chadet_core.model.config import STEM_KEYS_GROUPNORM

    stemmed, paper = Chadet(ChadetConfig(**STEM_KEYS_GROUPNORM)), Chadet(ChadetConfig.paper("outdoor"))
    assert 1.0e6 <= sum(p.numel() for p in stemmed.parameters()) <= 1.25e6
    for encoder, cin in ((stemmed.rgb_encoder, 3), (stemmed.depth_encoder, 9)):
        stem = encoder.stages[0][0]
        assert isinstance(stem, ConvNormAct)
        assert (stem[0].in_channels, stem[0].kernel_size, stem[0].stride, stem[0].groups) == (cin, (3, 3), (2, 2), 1)
        assert all(isinstance(stage[0], DepthwiseBlock) for stage in encoder.stages[1:])
    assert isinstance(paper.rgb_encoder.stages[0][0], DepthwiseBlock)
    assert isinstance(Chadet(ChadetConfig()).depth_encoder.stages[0][0], DepthwiseBlock)     # the default
    assert paper.config.position_to == "rgbd" and paper.config.encoder_stem is False
    with pytest.raises(ValueError, match="position_to"):
        ChadetConfig(position_to="values")


def _net_inputs_and_every_head(config: ChadetConfig):
    """An untrained network with a non-trivial output head, inputs, and the knock-out of every head."""
    torch.manual_seed(0)
    net = Chadet(config).eval()
    with torch.no_grad():
        net.output_head.weight.normal_(std=0.1)
    everything = HeadAblation(frozenset((s.index, h) for s in net.config.decoder_stages for h in range(s.heads)))
    return net, make_inputs(64, 96, density=0.2, seed=4), everything


@pytest.mark.parametrize("depth_in_rgbd", [False, True])
def test_the_depth_features_reach_the_values_only_with_depth_in_rgbd(depth_in_rgbd):
    # In the paper's stage X_depth is only the query: with every head knocked out the depth
    # encoder cannot change the output. Fused into X_RGBD, it reaches it without attention.
    net, (image, sparse, K), everything = _net_inputs_and_every_head(ChadetConfig(depth_in_rgbd=depth_in_rgbd))
    last_block = net.depth_encoder.stages[-1][-1]
    with torch.no_grad():
        before = net(image, sparse, K, everything)
        for p in last_block.parameters():
            p.add_(torch.randn_like(p))
        changed = float((net(image, sparse, K, everything) - before).abs().max())
    if depth_in_rgbd:
        assert changed > 1e-4
    else:
        assert changed == 0.0


def test_the_full_resolution_level_reaches_the_output_past_the_attention_and_is_off_by_default():
    # The level reads the five raw input channels and its weights reach the output on their own
    # path, not through the attention: with every head knocked out they still change it.
    assert Chadet(ChadetConfig()).full_resolution is None
    with pytest.raises(ValueError, match="full_resolution_width"):
        ChadetConfig(full_resolution_width=-1)
    net, (image, sparse, K), everything = _net_inputs_and_every_head(ChadetConfig(full_resolution_width=8))
    assert net.full_resolution.inputs[0][0].in_channels == 5
    with torch.no_grad():
        before = net(image, sparse, K, everything)
        for p in net.full_resolution.parameters():
            p.add_(torch.randn_like(p))
        changed = net(image, sparse, K, everything) - before
    assert float(changed.abs().max()) > 1e-4
    assert before.shape == changed.shape == (1, 1, 64, 96)


@pytest.mark.parametrize("domain", ["outdoor", "indoor"])
def test_the_wide_fine_levels_merge_densely_stay_in_the_parameter_bound_and_fold_for_inference(domain):
    import copy

    from chadet_core.inference.predictor import prepare_for_inference
    from chadet_core.model.config import WIDE_FINE_LEVELS

    with pytest.raises(ValueError, match="full_resolution_merge must be one of pointwise, dense"):
        ChadetConfig(full_resolution_width=8, full_resolution_merge="sum")
    config = ChadetConfig.for_domain(domain, **WIDE_FINE_LEVELS)
    torch.manual_seed(0)
    net = Chadet(config)
    assert 1.0e6 <= sum(p.numel() for p in net.parameters()) <= 1.25e6
    merge = [m for m in net.full_resolution.merge.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(m.in_channels, m.out_channels, m.kernel_size) for m in merge] == [(48, 24, (3, 3)), (24, 24, (3, 3))]
    pointwise = Chadet(ChadetConfig.for_domain(domain, full_resolution_width=24)).full_resolution.merge
    assert [m.kernel_size for m in pointwise.modules() if isinstance(m, torch.nn.Conv2d)] == [(1, 1)]
    image, sparse = torch.rand(1, 3, 48, 80), (torch.rand(1, 1, 48, 80) < 0.1) * 0.5 * config.max_depth
    K = torch.tensor([[60.0, 0.0, 40.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]])
    with torch.no_grad():
        net.train()
        for _ in range(3):      # BatchNorm statistics away from their initial values, so that folding shows
            net(image, sparse, K)
        expected = net.eval()(image, sparse, K)
        folded = prepare_for_inference(copy.deepcopy(net))(image, sparse, K)
    assert expected.shape == (1, 1, 48, 80)
    torch.testing.assert_close(folded, expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("position_to", ["keys", "rgbd"])
def test_the_positional_encoding_reaches_the_output_through_the_keys_alone(position_to):
    # K enters the network only through the 3D positional encoding. On the keys, it can change
    # the depth only by moving attention: with every head knocked out the output ignores K.
    net, (image, sparse, K), everything = _net_inputs_and_every_head(ChadetConfig(position_to=position_to))
    wide = K.clone()
    wide[:, 0, 0] *= 1.5
    wide[:, 1, 1] *= 1.5
    with torch.no_grad():
        moved = float((net(image, sparse, K) - net(image, sparse, wide)).abs().max())
        headless = net(image, sparse, K, everything) - net(image, sparse, wide, everything)
        moved_without_heads = float(headless.abs().max())
    assert moved > 1e-5
    if position_to == "keys":
        assert moved_without_heads == 0.0
    else:
        assert moved_without_heads > 1e-5


def test_an_inverted_residual_can_excite_its_output_and_is_far_smaller_there(make_frames):
    from chadet_core.inference.predictor import Predictor, frame_tensors
    from chadet_core.model.blocks import InvertedResidual

    hidden, output = (ChadetConfig.for_domain("indoor", encoder_expansion=4, encoder_excite=place)
                      for place in ("hidden", "output"))
    torch.manual_seed(0)
    net = Chadet(output)
    blocks = [m for m in net.depth_encoder.modules() if isinstance(m, InvertedResidual)]
    assert [b.excite.fc1.in_channels for b in blocks[-2:]] == [output.channels[-1]] * 2
    n_hidden = sum(p.numel() for p in Chadet(hidden).parameters())
    assert sum(p.numel() for p in net.parameters()) < n_hidden - 250_000
    frame = make_frames(1, height=72, width=136)[0]
    with torch.no_grad():
        expected = net.eval()(*frame_tensors(frame))[0, 0].numpy()
    # BatchNorm folded, channels-last: the squeeze-excite after the projection folds as well.
    assert abs(Predictor(net, "chadet").predict(frame).depth - expected).max() < 1e-3
    with pytest.raises(ValueError, match="encoder_excite"):
        ChadetConfig(encoder_excite="input")


def test_a_unet_stage_fuse_trains_every_weight_where_the_papers_leaves_the_null_inputs_dead():
    # Z_{k-1} of the coarsest stage is the paper's null matrix: the weights of its 3x3 fuse that
    # read it get no gradient. The U-Net fuse does not read it, so every weight gets one.
    image, sparse, K = make_inputs(64, 96, b=2, density=0.2, seed=5)
    dead = {}
    for fuse in ("conv", "unet"):
        torch.manual_seed(0)
        net = Chadet(ChadetConfig(stage_fuse=fuse, depth_in_rgbd=True, refine_kernel=1)).train()
        net(image, sparse, K).mean().backward()
        first = net.stages[0].fuse[0]
        conv = first if isinstance(first, torch.nn.Conv2d) else first[0]
        dead[fuse] = float(conv.weight.grad.abs().amax(dim=(0, 2, 3)).eq(0).sum())
        assert net.stages[0].refine_depth.conv[0].kernel_size == (1, 1)
        if fuse == "unet":
            width = net.config.channels[-1]
            assert conv.in_channels == 2 * width                          # [X_RGB, X_depth]
            assert net.stages[1].fuse[0][0].in_channels == 3 * net.config.channels[-2]
            assert all(stage.refine_rgbd is None for stage in net.stages)
    assert dead == {"conv": net.config.channels[-1], "unet": 0.0}
    with pytest.raises(ValueError, match="stage_fuse"):
        ChadetConfig(stage_fuse="add")
    with pytest.raises(ValueError, match="refine_kernel"):
        ChadetConfig(refine_kernel=5)


@pytest.mark.parametrize("depth_input", ["sparse_to_dense", "pull_push", "both"])
def test_the_depth_encoder_reads_the_learned_maps_unless_told_to_read_the_pull_push_and_the_points(depth_input):
    config = ChadetConfig(depth_input=depth_input, depth_in_rgbd=True)
    net, (image, sparse, K), _ = _net_inputs_and_every_head(config)
    assert net.depth_encoder.stages[0][0].depthwise[0].in_channels == config.depth_input_channels
    assert config.depth_input_channels == {"sparse_to_dense": 9, "pull_push": 2, "both": 11}[depth_input]
    if depth_input == "pull_push":               # no learned map is read, so none is computed
        assert net.sparse_to_dense.features is None
    else:
        with torch.no_grad():
            before = net(image, sparse, K)
            for p in net.sparse_to_dense.features.parameters():
                p.add_(torch.randn_like(p))
            assert float((net(image, sparse, K) - before).abs().max()) > 1e-5
    with pytest.raises(ValueError, match="pull_push_confidence"):
        ChadetConfig.paper("outdoor", depth_input="pull_push")
    with pytest.raises(ValueError, match="depth_input"):
        ChadetConfig(depth_input="lidar")


def test_the_session_22_network_builds_within_the_parameter_budget_and_reads_no_null_input():
    from chadet_core.model.config import INVERTED_RESIDUAL_UNET_LEVELS

    config = ChadetConfig.for_domain("indoor", **INVERTED_RESIDUAL_UNET_LEVELS)
    net = Chadet(config)
    assert 1.0e6 <= sum(p.numel() for p in net.parameters()) <= 1.25e6
    assert net.depth_encoder.stages[0][0][0].in_channels == 2       # the stem on [pull-push, sparse]
    assert not net.stages[0].reads_previous and all(stage.reads_previous for stage in net.stages[1:])
    image, sparse, K = make_inputs(64, 96, density=0.2, seed=6)
    assert net.eval()(image, sparse, K).shape == (1, 1, 64, 96)


def test_the_transposed_upsample_is_one_2x2_transposed_conv_and_takes_no_skip():
    from chadet_core.model.decoder import TransposedUpsample

    config = ChadetConfig(stage_fuse="unet", depth_in_rgbd=True, upsample="transposed")
    net = Chadet(config)
    assert all(isinstance(up, TransposedUpsample) and up.up.kernel_size == (2, 2) for up in net.upsamples)
    assert [up.up.out_channels for up in net.upsamples] == [64, 32, 16, 16]
    paper = sum(p.numel() for p in Chadet(ChadetConfig(stage_fuse="unet", depth_in_rgbd=True)).parameters())
    assert sum(p.numel() for p in net.parameters()) < paper - 50_000
    image, sparse, K = make_inputs(48, 80, density=0.2, seed=7)
    assert net.eval()(image, sparse, K).shape == (1, 1, 48, 80)
    with pytest.raises(ValueError, match="depth_in_skip"):
        ChadetConfig(upsample="transposed", depth_in_skip=True)
    with pytest.raises(ValueError, match="upsample"):
        ChadetConfig(upsample="bilinear")


def test_a_zero_gamma_attention_branch_starts_switched_off_and_turns_on_after_one_step(make_frames):
    from chadet_core.inference.predictor import Predictor, frame_tensors

    config = ChadetConfig.for_domain("indoor", stage_fuse="unet", depth_in_rgbd=True, attention_norm=True)
    net, (image, sparse, K), everything = _net_inputs_and_every_head(config)
    with torch.no_grad():
        with_heads, without_heads = net(image, sparse, K), net(image, sparse, K, everything)
    torch.testing.assert_close(with_heads, without_heads, rtol=0, atol=0)
    net.train()
    (net(image, sparse, K) - 2.0).square().mean().backward()
    attention = net.stages[-1].attention
    assert float(attention.project[1].weight.grad.abs().max()) > 0      # the scale learns first
    assert float(attention.to_v[0].weight.grad.abs().max()) == 0.0      # the branch behind it waits
    torch.optim.Adam(net.parameters(), lr=1e-2).step()
    net.eval()
    with torch.no_grad():
        moved = float((net(image, sparse, K) - net(image, sparse, K, everything)).abs().max())
    assert moved > 1e-4
    # BatchNorm after the projection folds into it: the app's network gives the same depth.
    frame = make_frames(1, height=72, width=136)[0]
    with torch.no_grad():
        expected = net(*frame_tensors(frame))[0, 0].numpy()
    assert abs(Predictor(net, "chadet").predict(frame).depth - expected).max() < 1e-3
    with pytest.raises(ValueError, match="attention_norm"):
        ChadetConfig(attention_norm=True, normalization="none")


def test_the_session_23_network_builds_within_the_parameter_budget():
    from chadet_core.model.config import UNET_LEVELS_ZERO_GAMMA

    net = Chadet(ChadetConfig.for_domain("indoor", **UNET_LEVELS_ZERO_GAMMA))
    assert 1.0e6 <= sum(p.numel() for p in net.parameters()) <= 1.25e6
    assert all(not stage.attention.project[1].weight.detach().any() for stage in net.stages)


@pytest.mark.parametrize("depth_input", ["pull_push", "both"])
def test_the_zero_gamma_networks_have_no_dead_weights(depth_input):
    # On the pull-push input the depth encoder reads no learned sparse-to-dense map, so none is
    # computed: dead weights got no gradient, and a two-process run (DistributedDataParallel)
    # refused the network. The default network ("both") reads the maps and trains them.
    from chadet_core.model.config import UNET_LEVELS_ZERO_GAMMA

    config = ChadetConfig.for_domain("outdoor", **{**UNET_LEVELS_ZERO_GAMMA, "depth_input": depth_input})
    assert config.sparse_to_dense_features == {"pull_push": 0, "both": 8}[depth_input]
    assert (config == ChadetConfig.for_domain("outdoor")) == (depth_input == "both")
    torch.manual_seed(1)
    net = Chadet(config).train()
    assert (net.sparse_to_dense.features is None) == (depth_input == "pull_push")
    image, sparse, K = make_inputs(64, 96, b=2, density=0.2)
    out = net.forward_intermediates(image, sparse, K)
    (out.depth.mean() + sum(s.mean() for s in out.stage_depths)).backward()
    assert [n for n, p in net.named_parameters() if p.grad is None] == []
    # Only the branch behind each zero-gamma scale (the attention, its input norms, the query's
    # refinement, the keys' positional encoding) waits for that scale to move; the scale does not.
    waiting = {n.split(".")[2] for n, p in net.named_parameters() if not p.grad.abs().sum()}
    assert waiting == {"attention", "norm_depth", "norm_rgbd", "position", "refine_depth"}, waiting
    assert all(bool(stage.attention.project[1].weight.grad.abs().sum()) for stage in net.stages)


def test_candidate_selection_starts_at_the_networks_depth_never_picks_an_absent_map_and_learns_a_side():
    from chadet_core.model.selection import CandidateSelection

    torch.manual_seed(0)
    selection = CandidateSelection(4, candidates=2)
    selection.reset_parameters()
    features = torch.randn(1, 4, 8, 8)
    own = torch.full((1, 1, 8, 8), 10.0)
    near, far = torch.full_like(own, 5.0), torch.full_like(own, 40.0)
    untrained = selection(features, own, torch.cat([near, far], dim=1))
    assert 0.0 < float((untrained - own).abs().max().detach()) < 0.5   # 98 % on the network's own depth
    # However strongly the weights favour them, absent (0) candidates get no weight at all.
    with torch.no_grad():
        selection.weights.bias[:2] = 50.0
    assert torch.equal(selection(features, own, torch.zeros(1, 2, 8, 8)), own)
    # An object boundary: columns 0-3 are the foreground (the near points' depth), 4-7 the
    # background; the network's own depth blends the two. Told by the features which side a pixel
    # is on, the selection learns to pick the right map on each side.
    selection.reset_parameters()
    side = torch.zeros(1, 4, 8, 8)
    side[:, 0, :, :4] = 1.0
    side[:, 1, :, 4:] = 1.0
    truth = torch.where(side[:, :1] > 0, near, far)
    blended = torch.full_like(own, 22.5)
    optimizer = torch.optim.Adam(selection.parameters(), lr=0.2)
    errors = []
    for _ in range(60):
        loss = (selection(side, blended, torch.cat([near, far], dim=1)) - truth).abs().mean()
        errors.append(float(loss.detach()))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert errors[0] > 15.0 and errors[-1] < 1.0


def test_candidate_selection_is_off_by_default_and_reaches_the_output_when_on():
    assert Chadet(ChadetConfig()).selection is None
    config = ChadetConfig.for_domain("outdoor", candidate_selection=True)
    net, (image, sparse, K), _ = _net_inputs_and_every_head(config)
    assert net.selection.weights.out_channels == net.sparse_to_dense.num_local_candidates + 1 == 9
    with torch.no_grad():
        before = net(image, sparse, K)
        net.selection.weights.bias[-1] = -6.0   # the candidate maps take over
        after = net(image, sparse, K)
    assert float((after - before).abs().max()) > 1e-2
    assert after.shape == (1, 1, 64, 96) and bool(torch.isfinite(after).all())
