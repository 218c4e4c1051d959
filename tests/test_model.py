"""CHADET network: shapes, range, gradients, attention semantics, knock-outs, bad input."""
from __future__ import annotations

import pytest
import torch

from chadet_core.errors import UserInputError
from chadet_core.geometry.camera import scale_intrinsics
from chadet_core.model import Chadet, ChadetConfig, HeadAblation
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


@pytest.mark.parametrize("domain", ["outdoor", "indoor"])
def test_the_shipped_and_the_paper_network_have_the_papers_1_1_m_parameters(domain):
    for config in (ChadetConfig.for_domain(domain), ChadetConfig.paper(domain)):
        n = sum(p.numel() for p in Chadet(config).parameters())
        assert 1.0e6 <= n <= 1.25e6, (config, n)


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
    with pytest.raises(ValueError, match=r"each dividing its stage.s channels, got \(3, 2, 4, 4\)"):
        ChadetConfig(heads=(3, 2, 4, 4))
    with pytest.raises(ValueError, match="unknown fields"):
        ChadetConfig.from_dict({**cfg.to_dict(), "chanels": [1]})


def test_a_config_dict_missing_a_field_is_refused_not_filled_from_the_defaults():
    stored = ChadetConfig.for_domain("indoor").to_dict()
    del stored["pull_push_planes"]
    with pytest.raises(ValueError, match=r"missing fields \['pull_push_planes'\]"):
        ChadetConfig.from_dict(stored)


@pytest.mark.parametrize("field,value,expected", [
    ("query", "rgb", "one of depth, image"), ("windows", (2, 2, 4), "one positive window per stage"),
    ("min_pool_sizes", (4,), "odd positive kernel sizes"), ("drop_path", 1.0, r"in \[0, 1\)"), ("min_depth", 200.0, "> 0 and below max_depth"),
    ("sparse_to_dense_channels", 0, ">= 1"), ("qk_ratio", 0.0, r"in \(0, 1\]"),
])
def test_each_config_field_is_checked_against_its_rule_and_the_error_names_it(field, value, expected):
    with pytest.raises(UserInputError, match=f"{field} must be {expected}, got"):
        ChadetConfig(**{field: value})


def test_the_registry_names_each_network_once_for_either_domain():
    from chadet_core.model import NETWORKS, network_config, network_name

    assert set(NETWORKS) == {"chadet", "chadet-paper"}
    assert ChadetConfig() == network_config("chadet", "outdoor")
    for domain in ("outdoor", "indoor"):
        assert network_name(ChadetConfig.for_domain(domain)) == "chadet"
        assert network_name(ChadetConfig.paper(domain, drop_path=0.3)) == "chadet-paper"
    assert network_name(ChadetConfig(channels=(8, 16, 32, 64))) is None
    with pytest.raises(UserInputError, match="unknown network 'wide': expected one of chadet, chadet-paper"):
        network_config("wide", "outdoor")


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


@pytest.mark.parametrize("pull_push_confidence", [2.0, 0.0])
def test_untrained_network_outputs_about_the_filled_quasi_dense_map(pull_push_confidence):
    from chadet_core.model.chadet import depth_to_logit, sigmoid_to_depth
    from chadet_core.model.sparse_to_dense import fill_from_coarser

    assert sigmoid_to_depth(torch.tensor(depth_to_logit(12.0, 1.5, 100.0)), 1.5, 100.0).item() == pytest.approx(12.0)
    torch.manual_seed(0)
    net = Chadet(ChadetConfig.for_domain("indoor", pull_push_confidence=pull_push_confidence)).eval()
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
    module = Chadet(ChadetConfig.for_domain("indoor", pull_push_confidence=0.0)).sparse_to_dense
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
    net = Chadet(ChadetConfig.for_domain("indoor", residual_to_quasi_dense=False)).eval()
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


def _net_inputs_and_every_head(config: ChadetConfig):
    """An untrained network with a non-trivial output head, inputs, and the knock-out of every head."""
    torch.manual_seed(0)
    net = Chadet(config).eval()
    with torch.no_grad():
        net.output_head.weight.normal_(std=0.1)
    everything = HeadAblation(frozenset((s.index, h) for s in net.config.decoder_stages for h in range(s.heads)))
    return net, make_inputs(64, 96, density=0.2, seed=4), everything
