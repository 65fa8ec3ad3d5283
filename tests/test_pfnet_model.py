"""PF-net's models: the observation model against a naive per-particle implementation,
its symmetries, the TF1 layer semantics, every sensor and map mode, the transition
model's maths and statistics, the binding API inside a ParticleFilter, bad inputs."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from pfnets.bench.pfnet import (
    bench_observation,
    bench_train_iteration,
    random_map,
    random_observation,
)
from pfnets.errors import PfnetsError
from pfnets.filtering import Belief, ParticleFilter
from pfnets.geometry import compose, wrap_angle
from pfnets.localization import (
    MAP_MODES,
    SENSORS,
    FilterSettings,
    PFNetConfig,
    PFNetObservation,
    PFNetTransition,
    build_pfnet,
    encode_observation,
    lidar_image,
    local_maps,
    map_mode_channels,
)
from pfnets.localization.layers import (
    LayerNorm2d,
    LocallyConnected2d,
    ParallelConv,
    as_channels_last,
    max_pool_same,
)
from pfnets.localization.local_maps import PreparedMap


def model(seed: int = 0, **overrides) -> PFNetObservation:
    torch.manual_seed(seed)
    net = PFNetObservation(replace(PFNetConfig(), **overrides))
    # Random LayerNorm affines and biases, so that a wrong layout or order shows.
    with torch.no_grad():
        for name, p in net.named_parameters():
            if "norm" in name or "bias" in name:
                p.add_(0.3 * torch.randn_like(p))
    return net


def setup(batch=2, particles=6, sensor="rgb", mode="walls", seed=0):
    maps = random_map(batch, 300, map_mode_channels(mode), seed)
    g = torch.Generator().manual_seed(seed)
    states = torch.rand(batch, particles, 3, generator=g) * torch.tensor([6.0, 6.0, 6.28])
    return maps, states, random_observation(sensor, batch, seed=seed)


# ---------------------------------------------------------------- naive reference


def _tf_same_pool(x):
    """TF 'same' 3x3/2 max-pooling written out: -inf padding after, then 'valid' pooling."""
    return F.max_pool2d(F.pad(x, (0, 1, 0, 1), value=-math.inf), 3, 2)


def _convs(conv: ParallelConv, x):
    return torch.cat(
        [
            F.conv2d(x, w, b, padding=d * (k - 1) // 2, dilation=d)
            for w, b, (_, k, d) in zip(conv.weights, conv.biases, conv.specs, strict=True)
        ],
        1,
    )


def _norm(norm: LayerNorm2d, x):
    h, w, c = norm.shape
    weight, bias = norm.weight.permute(2, 0, 1), norm.bias.permute(2, 0, 1)
    return F.relu(F.layer_norm(x, (c, h, w), weight, bias, norm.eps))


def _lc(layer: LocallyConnected2d, x):
    cols = F.unfold(x, layer.kernel)  # (1, C*k*k, P), columns (c, dy, dx)
    weight = layer.weight.reshape(cols.shape[-1], -1, layer.out_channels)
    out = (cols[0].t()[:, :, None] * weight).sum(1).t() + layer.bias.t()  # (F, P)
    return F.relu(out).reshape(1, layer.out_channels, *layer.out_size)


def naive_log_likelihood(net: PFNetObservation, prepared: PreparedMap, states, observation):
    """One particle at a time, as the authors' code: the observation features of the element
    tiled to every particle and concatenated with its map features (24 channels), then the
    locally-connected layers on all 24 channels; each particle's local map on its own."""
    image = net.encode(observation).to(states.dtype)
    out = torch.empty(states.shape[:2], dtype=states.dtype)
    mb, ob = net.map_branch, net.observation_branch
    for b in range(states.shape[0]):
        element = PreparedMap(
            prepared.maps[b : b + 1],
            prepared.resolution[b : b + 1],
            prepared.origin[b : b + 1],
            prepared.cell,
        )
        o = _norm(ob.norm1, _tf_same_pool(_convs(ob.conv1, image[b : b + 1])))
        o = _norm(ob.norm2, _tf_same_pool(_convs(ob.conv2, o)))
        for k in range(states.shape[1]):
            local = local_maps(element, states[b : b + 1, k : k + 1])[0]  # (1, C, 28, 28)
            m = _norm(mb.norm1, _convs(mb.conv1, local))
            m = _norm(mb.norm2, _convs(mb.conv2, _tf_same_pool(m)))
            joint = torch.cat([m, o], 1)
            x = torch.cat([_lc(net.joint3, joint), _lc(net.joint5, F.pad(joint, (1, 1, 1, 1)))], 1)
            x = F.max_pool2d(x, 3, 2)  # 'valid'
            out[b, k] = net.dense(x.permute(0, 2, 3, 1).reshape(1, -1))[0, 0]
    return out


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fast_path_equals_naive_per_particle(dtype):
    net = model(chunk_size=4).to(dtype)
    maps, states, obs = setup(batch=2, particles=5 if dtype == torch.float32 else 3)
    states = states.to(dtype)
    bound = net.bind(maps)
    fast = bound(states, obs)
    naive = naive_log_likelihood(net, bound.prepared, states, obs)
    assert fast.shape == states.shape[:2] and fast.dtype == dtype
    assert fast.std() > 0.1  # the outputs differ between particles: the test is not vacuous
    tol = 1e-5 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(fast, naive, atol=tol, rtol=tol)


def test_chunking_and_layouts_do_not_change_the_result():
    maps, states, obs = setup(batch=3, particles=7, mode="walls+doors")
    reference = model(
        map_mode="walls+doors", chunk_size=None, merge_convs=False, channels_last=False
    )
    expected = reference.bind(maps)(states, obs)
    for overrides in [dict(chunk_size=3), dict(chunk_size=5, channels_last=False), dict()]:
        other = model(map_mode="walls+doors", **overrides)
        other.load_state_dict(reference.state_dict())
        torch.testing.assert_close(other.bind(maps)(states, obs), expected, atol=1e-5, rtol=1e-5)


def test_bf16_fast_path_within_tolerance():
    maps, states, obs = setup(batch=2, particles=100)
    exact = model()
    fast = model(bf16=True)
    fast.load_state_dict(exact.state_dict())
    with torch.no_grad():
        ref, out = exact.bind(maps)(states, obs), fast.bind(maps)(states, obs)
    assert out.dtype == torch.float32
    spread = ref.max() - ref.min()
    assert (out - ref).abs().max() <= 0.02 * spread
    assert torch.corrcoef(torch.stack([ref.flatten(), out.flatten()]))[0, 1] > 0.999


def test_permutation_equivariant_and_independent_of_k():
    net = model()
    maps, states, obs = setup(batch=2, particles=50)
    bound = net.bind(maps)
    with torch.no_grad():
        full = bound(states, obs)
        perm = torch.randperm(50, generator=torch.Generator().manual_seed(3))
        torch.testing.assert_close(bound(states[:, perm], obs), full[:, perm], atol=1e-5, rtol=0)
        torch.testing.assert_close(bound(states[:, :5], obs), full[:, :5], atol=1e-5, rtol=0)
        torch.testing.assert_close(bound(states[:, 17:18], obs), full[:, 17:18], atol=1e-5, rtol=0)


def test_parameter_count_is_the_papers():
    net = build_pfnet()
    count = sum(p.numel() for p in net.parameters())
    assert 1.70e6 <= count <= 1.78e6, count
    joint = sum(p.numel() for n, p in net.named_parameters() if "joint" in n)
    assert joint > count / 2  # most of them in the locally-connected layers
    assert net.observation.kernels()[-1] is net.observation.dense.weight
    assert all(k.dim() >= 2 for k in net.observation.kernels())


@pytest.mark.parametrize("sensor", list(SENSORS))
@pytest.mark.parametrize("mode", list(MAP_MODES))
def test_every_sensor_and_map_mode(sensor, mode):
    net = build_pfnet(sensor=sensor, map_mode=mode)
    maps, states, obs = setup(batch=2, particles=3, sensor=sensor, mode=mode)
    assert maps.map.shape[1] == net.config.map_channel_count == map_mode_channels(mode)
    out = net.observation.bind(maps)(states, obs)
    assert out.shape == (2, 3) and torch.isfinite(out).all()
    assert net.config.dataset_map_channels == MAP_MODES[mode]
    assert set(net.config.dataset_sensors) == set(obs)


def test_bound_model_in_a_particle_filter_trains():
    net = build_pfnet(PFNetConfig(sigma_t=0.05, sigma_r=0.1, learn_sigmas=True))
    maps, _, _ = setup(batch=2)
    steps = 3
    obs = random_observation("rgb", 2, steps)
    controls = torch.tensor([0.3, 0.0, 0.1]).expand(2, steps, 3)
    pf = net.particle_filter(maps, FilterSettings())
    assert isinstance(pf, ParticleFilter)
    assert {id(p) for p in net.parameters()} == {id(p) for p in pf.parameters()}
    states = torch.rand(2, 8, 3) * 5
    out = pf.run(Belief(states), controls, obs)
    assert out.estimates.shape == (2, steps, 3)
    out.estimates.sum().backward()
    assert net.observation.joint5.weight.grad.abs().sum() > 0
    assert net.observation.map_branch.conv1.weights[0].grad.abs().sum() > 0
    assert net.transition.raw_sigmas.grad.abs().sum() > 0
    # The explicit form, with a bound model and the generic filter.
    bound = net.observation.bind(maps)
    pf2 = ParticleFilter(net.transition, bound, resampler=None, angular=2)
    assert pf2.step(Belief(states), None, {"rgb": obs["rgb"][:, 0]}).states.shape == (2, 8, 3)


# ----------------------------------------------------------------- TF1 semantics


@pytest.mark.parametrize("side", [28, 56, 14])
def test_max_pool_same_is_tensorflows(side):
    x = torch.randn(2, 3, side, side)
    torch.testing.assert_close(max_pool_same(x), _tf_same_pool(x))
    assert max_pool_same(x).shape[-1] == side // 2


@pytest.mark.parametrize("channels_last", [False, True])
def test_layer_norm_over_hwc_with_per_element_affine(channels_last):
    norm = LayerNorm2d(5, 4, 3, relu=False)
    with torch.no_grad():
        norm.weight.normal_()
        norm.bias.normal_()
    x = torch.randn(6, 5, 4, 3) * 3 + 1
    if channels_last:
        x = as_channels_last(x)
    y = norm(x)
    flat = x.permute(0, 2, 3, 1).reshape(6, -1)
    mean, var = flat.mean(1, keepdim=True), flat.var(1, unbiased=False, keepdim=True)
    ref = (flat - mean) / torch.sqrt(var + norm.eps) * norm.weight.reshape(-1) + norm.bias.reshape(
        -1
    )
    torch.testing.assert_close(y.permute(0, 2, 3, 1).reshape(6, -1), ref, atol=1e-5, rtol=1e-5)


def test_parallel_conv_merged_equals_separate():
    specs = [(6, 3, 1), (4, 5, 1), (3, 7, 1), (2, 7, 2), (2, 7, 3)]
    torch.manual_seed(0)
    conv = ParallelConv(2, specs, merge=True)
    x = torch.randn(3, 2, 28, 28)
    merged = conv(x)
    conv.merge = False
    torch.testing.assert_close(merged, conv(x), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(merged, _convs(conv, x), atol=1e-5, rtol=1e-5)
    assert merged.shape == (3, 17, 28, 28)


def test_locally_connected_untied_weights():
    torch.manual_seed(0)
    layer = LocallyConnected2d(3, 2, (6, 5), 3)
    x = torch.randn(4, 3, 6, 5)
    out = layer(x, relu=False)
    assert out.shape == (4, 2, 4, 3)
    for y in range(4):
        for xx in range(3):
            p = y * 3 + xx
            patch = x[:, :, y : y + 3, xx : xx + 3]
            expected = torch.einsum("ncij,cijf->nf", patch, layer.weight[p]) + layer.bias[p]
            torch.testing.assert_close(out[:, :, y, xx], expected, atol=1e-5, rtol=1e-5)


# ------------------------------------------------------------------ observations


def test_observation_scaling():
    rgb = (
        torch.tensor([0, 255], dtype=torch.uint8).repeat_interleave(3 * 56 * 56).view(2, 3, 56, 56)
    )
    torch.testing.assert_close(
        encode_observation("rgb", rgb)[:, :, 0, 0], torch.tensor([[-1.0] * 3, [1.0] * 3])
    )
    depth = torch.stack([torch.zeros(1, 56, 56), torch.full((1, 56, 56), 10.0)])
    torch.testing.assert_close(
        encode_observation("depth", depth).flatten(1)[:, 0], torch.tensor([-1.0, 1.0])
    )
    both = encode_observation("rgbd", {"rgb": rgb, "depth": depth})
    assert both.shape == (2, 4, 56, 56)
    stacked = torch.cat([rgb.float(), depth], 1)
    torch.testing.assert_close(encode_observation("rgbd", stacked), both)


def test_lidar_image_geometry():
    beams = 54
    angles = math.radians(30) - (torch.arange(beams) + 0.5) * math.radians(60) / beams
    # A wall perpendicular to the heading 2 m ahead: beam i reads 2 / cos(angle_i).
    ranges = (2.0 / torch.cos(angles))[None]
    image = lidar_image(ranges)[0, 0]  # (56, 56), pixel 8 cm
    ahead = (56 - torch.arange(56) - 0.5)[:, None].expand(56, 56) * 0.08
    hits = image == 1
    assert hits.any() and (ahead[hits] - 2.0).abs().max() <= 0.08
    assert (ahead[image == -1] < 2.0).all()
    assert (image[ahead > 2.1] == 0).all()  # behind the wall: unobserved
    # Outside the field of view (+-30 degrees): unobserved, on both sides.
    assert image[55, 0] == 0 and image[55, 55] == 0 and image[40, 27] == -1
    # Beam 0 is the leftmost: a short reading there hits the left half of the image.
    short = torch.full((1, beams), 10.0)
    short[0, 0] = 1.0
    hit = (lidar_image(short)[0, 0] == 1).nonzero()
    assert len(hit) > 0 and (hit[:, 1] < 28).all()
    # A beam at max range hits nothing: all free within the window.
    assert (lidar_image(torch.full((1, beams), 10.0)) != 1).all()


def test_lidar_image_after_inference_mode_still_trains():
    """The window's geometry is cached across calls: made first under inference mode
    (as `pfnets bench` runs), it must still serve a later call that autograd tracks."""
    ranges = torch.rand(2, 40) * 5 + 0.5  # a layout no other test uses: a fresh cache entry
    with torch.inference_mode():
        first = lidar_image(ranges)
    tracked = ranges.clone().requires_grad_()
    again = lidar_image(tracked)
    assert torch.equal(first, again.detach()) and not again.is_inference()


# -------------------------------------------------------------------- transition


def test_transition_without_noise_is_odometry_composition():
    g = torch.Generator().manual_seed(0)
    states = torch.rand(3, 10, 3, generator=g) * 4 - 2
    control = torch.randn(3, 3, generator=g)
    out = PFNetTransition()(states, control)
    expected = compose(states, control[:, None, :].expand_as(states))
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)
    assert (out[..., 2] >= -math.pi).all() and (out[..., 2] < math.pi).all()


def test_transition_noise_statistics_and_order():
    sigma_t, sigma_r, n = 0.04, 0.2, 40_000
    g = torch.Generator().manual_seed(1)
    model = PFNetTransition(sigma_t, sigma_r, generator=g)
    states = torch.zeros(1, n, 3)
    control = torch.tensor([[1.0, 0.0, 0.5]])
    out = model(states, control)
    heading_noise = wrap_angle(out[0, :, 2] - 0.5)
    # Order: the translation is rotated by the *noisy* heading; only the x, y noise is added.
    residual_x = out[0, :, 0] - torch.cos(heading_noise)
    residual_y = out[0, :, 1] - torch.sin(heading_noise)
    se = 4 / math.sqrt(n)  # 4 standard errors, relative
    for sample, sigma in [(heading_noise, sigma_r), (residual_x, sigma_t), (residual_y, sigma_t)]:
        assert abs(sample.mean()) < se * sigma
        assert abs(sample.std() / sigma - 1) < se / math.sqrt(2) * 1.5
    # Had the odometry been rotated by the noise-free heading, residual_y would carry
    # sin(noise) ~ 0.2 rad of spread, not 0.04 m.
    assert residual_y.std() < 0.05
    # Mean displacement: E[cos(noise)] = exp(-sigma_r^2 / 2).
    mean_x = out[0, :, 0].mean()
    assert abs(mean_x - math.exp(-(sigma_r**2) / 2)) < 4 * out[0, :, 0].std() / math.sqrt(n)


def test_transition_generator_reproducible_and_sigmas_learned():
    states, control = torch.zeros(2, 5, 3), torch.tensor([[0.5, 0.1, 0.2]] * 2)
    a = PFNetTransition(0.1, 0.1, generator=torch.Generator().manual_seed(5))(states, control)
    b = PFNetTransition(0.1, 0.1, generator=torch.Generator().manual_seed(5))(states, control)
    torch.testing.assert_close(a, b, atol=0, rtol=0)
    learned = PFNetTransition(0.04, math.radians(5), learn_sigmas=True)
    torch.testing.assert_close(learned.sigmas, torch.tensor([0.04, math.radians(5)]))
    assert learned.raw_sigmas.requires_grad
    out = learned(states, control)
    (out[..., :2] ** 2).sum().add(out[..., 2].pow(2).sum()).backward()
    assert torch.isfinite(learned.raw_sigmas.grad).all() and (learned.raw_sigmas.grad != 0).all()
    with pytest.raises(ValueError, match="learn_sigmas needs"):
        PFNetTransition(0.0, 0.1, learn_sigmas=True)
    # Fixed sigmas are configuration, not state: loading weights trained with sigma 0
    # keeps the sigmas asked for (training 0, localization 4 cm / 5 deg).
    trained = build_pfnet().state_dict()
    localizer = build_pfnet(sigma_t=0.04, sigma_r=math.radians(5))
    localizer.load_state_dict(trained)
    localizer.load_state_dict({**trained, "transition.raw_sigmas": torch.zeros(2)})  # old format
    torch.testing.assert_close(localizer.transition.sigmas, torch.tensor([0.04, math.radians(5)]))


# --------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(sensor="sonar"), "unknown sensor 'sonar'; expected one of"),
        (dict(map_mode="walls+furniture"), "unknown map mode"),
        (dict(sigma_t=-1.0), "sigmas must be >= 0"),
        (dict(learn_sigmas=True), "learn_sigmas needs"),
        (dict(chunk_size=0), "chunk_size"),
    ],
)
def test_bad_config(overrides, message):
    with pytest.raises(ValueError, match=message):
        PFNetConfig(**overrides)


def test_bad_inputs_one_line_errors():
    net = build_pfnet()
    maps, states, obs = setup(batch=2, particles=3)
    bound = net.observation.bind(maps)
    cases = [
        (
            lambda: bound(states, torch.zeros(2, 1, 56, 56, dtype=torch.uint8)),
            r"expected observation for sensor rgb of shape \(B, 3, 56, 56\) = \(\*, 3, 56, 56\), "
            r"got \(2, 1, 56, 56\)",
        ),
        (lambda: bound(states, torch.zeros(2, 3, 64, 64)), r"got \(2, 3, 64, 64\)"),
        (
            lambda: bound(states, {"depth": torch.zeros(2, 1, 56, 56)}),
            r"needs observation\['rgb'\]",
        ),
        (lambda: bound(states[..., :2], obs), r"expected states of shape \(B, K, 3\)"),
        (lambda: bound(states[:1], obs), r"expected states of shape \(B, K, 3\) = \(2, \*, 3\)"),
        (lambda: bound(states, {"rgb": obs["rgb"][:1]}), "observation batch 1 does not match"),
        (
            lambda: net.observation.bind(replace(maps, map=torch.zeros(2, 2, 50, 50))),
            r"expected map \(B, 1, H, W\) for map mode walls, got \(2, 2, 50, 50\)",
        ),
        (lambda: net.transition(states, torch.zeros(2, 2)), r"expected control \(odometry\)"),
        (
            lambda: build_pfnet(sensor="lidar").observation.encode(
                {"lidar": torch.zeros(2, 3, 54)}
            ),
            r"expected observation for sensor lidar of shape \(B, beams\)",
        ),
    ]
    for call, message in cases:
        with pytest.raises(PfnetsError) as info:
            call()
        text = str(info.value)
        assert "\n" not in text
        assert re.search(message, text), text


# ------------------------------------------------------------------------- speed


def test_benchmarks_run_small():
    obs = bench_observation(ks=(20,), map_side=200, repeats=1, warmup=0)
    assert set(obs["ms_per_particle_step"]) == {20} and obs["ms_per_particle_step"][20] > 0
    train = bench_train_iteration(batch=2, particles=4, steps=2, map_side=150, repeats=1, warmup=0)
    assert train["train_iteration_s"] > 0


def test_bf16_training_step_runs_on_cpu():
    """The bf16 benchmark's autocast step runs the fast recipe end to end on the CPU
    (grid_sample, layer norms and the update under autocast), and the CPU feature
    probe names only bf16 instruction sets."""
    from pfnets.bench.pfnet import cpu_bf16_features

    fast = PFNetConfig(map_features="global", observation_width=0.25)
    train = bench_train_iteration(
        batch=2, particles=4, steps=2, map_side=150, repeats=1, warmup=0, config=fast, amp=True
    )
    assert train["bf16_autocast"] is True and train["train_iteration_s"] > 0
    assert set(cpu_bf16_features()) <= {"avx512_bf16", "amx_bf16", "amx_tile"}


#: The config fields of the files pfnets 0.1.0 wrote (the gen3 fast PF-nets were shipped
#: so, as kind pfnet): no backend, front_end, lidar_beams nor observation_scale yet.
OLD_CONFIG_FIELDS = (
    "bf16", "channels_last", "chunk_size", "depth_max", "learn_sigmas", "lidar_fov_deg",
    "lidar_max", "map_features", "map_mode", "merge_convs", "observation_width",
    "orientation_bins", "sensor", "sigma_r", "sigma_t",
)  # fmt: skip


def test_fast_pfnet_is_its_own_kind_and_old_files_convert(tmp_path):
    """The fast PF-net is the kind pfnet-fast; a file of the old layout (kind pfnet with
    map_features=global, the old config fields) loads as it, and a converted (re-saved)
    file gives bitwise-equal weights and log-likelihoods."""
    from pfnets.export import example_maps
    from pfnets.localization import (
        FastPFNet,
        PFNet,
        PFNetConfig,
        build_pfnet,
        load_model,
        save_model,
    )

    torch.manual_seed(5)
    made = build_pfnet(PFNetConfig(sensor="depth", map_features="global", observation_width=0.25))
    blob = torch.load(save_model(tmp_path / "made.pt", made), weights_only=False)
    old_config = {k: v for k, v in blob["config"].items() if k in OLD_CONFIG_FIELDS}
    assert len(old_config) == len(OLD_CONFIG_FIELDS) < len(blob["config"])
    blob.update(kind="pfnet", kind_version=1, pfnets="0.1.0", config=old_config)
    path = tmp_path / "fast-depth-old.pt"
    torch.save(blob, path)
    assert torch.load(path, weights_only=False)["kind"] == "pfnet"  # the old layout
    old, _ = load_model(path)
    assert isinstance(old, FastPFNet) and old.kind == "pfnet-fast"
    assert old.config == made.config  # the fields it lacks take their defaults
    for key, value in made.state_dict().items():
        assert torch.equal(old.state_dict()[key], value), key
    converted = save_model(tmp_path / "fast-depth.pt", old)
    assert torch.load(converted, weights_only=False)["kind"] == "pfnet-fast"
    new, _ = load_model(converted)
    assert type(new) is FastPFNet
    for (k1, a), (k2, b) in zip(old.state_dict().items(), new.state_dict().items(), strict=True):
        assert k1 == k2 and torch.equal(a, b)
    maps = example_maps(batch=1, channels=1)
    g = torch.Generator().manual_seed(3)
    states = torch.rand(1, 40, 3, generator=g) * torch.tensor([2.0, 1.8, 6.0]) + 0.1
    depth = torch.rand(1, 1, 56, 56, generator=g) * 4
    with torch.no_grad():
        want = old.observation_model(maps)(states, {"depth": depth})
        got = new.observation_model(maps)(states, {"depth": depth})
    assert torch.equal(want, got)
    # The faithful kind refuses the fast config, and build_pfnet picks the kind.
    with pytest.raises(PfnetsError, match="map_features"):
        PFNet(PFNetConfig(map_features="global"))
    assert type(build_pfnet(map_features="global")) is FastPFNet
    assert type(build_pfnet()) is PFNet
