"""The TorchScript and ONNX exports of PF-net's observation model (``pfnets.export``).

A faithful (``rgb``) and a fast (``fast-depth``) PF-net, of the configs the gen2 and gen3
models of those names were trained with (no shipped model is exportable: docs/export.md),
seeded and saved as model files, are exported once per module from their files, loaded
back with plain ``torch.jit.load`` (or onnxruntime) and compared with the eager model's
own interface (``observation_model(maps)``) on maps, particle counts and batch sizes
other than the ones the branches were traced with.
"""

from __future__ import annotations

import json

import pytest
import torch

from pfnets.cli import main as cli_main
from pfnets.errors import ConfigError, PfnetsError
from pfnets.export import (
    METADATA_FILE,
    check_export,
    example_inputs,
    example_maps,
    export_format,
    export_main,
    export_observation_model,
    load_metadata,
    map_features,
)
from pfnets.localization import MapBatch, PFNetConfig, build_pfnet, load_model, save_model

# torch >= 2.13 deprecates torch.jit (in favour of torch.export); TorchScript is the
# format exported here, so the deprecation notes of the loads below are expected.
pytestmark = pytest.mark.filterwarnings(r"ignore:.*torch\.jit:DeprecationWarning")

ATOL = 1e-4
#: The ONNX graph runs other kernels (onnxruntime's); measured ~5e-6 (rgb), ~1e-6 (fast-depth)
#: on the trained models of these configs.
ONNX_ATOL = 1e-4
#: The models exported: name, config (as the old shipped models of these names), variant.
MODELS = {
    "rgb": (PFNetConfig(sensor="rgb"), "faithful"),
    "fast-depth": (
        PFNetConfig(sensor="depth", map_features="global", observation_width=0.25),
        "fast",
    ),
}


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    """The model files of :data:`MODELS` by name (seeded weights), as a run writes them."""
    folder = tmp_path_factory.mktemp("models")
    files = {}
    for seed, (name, (config, _)) in enumerate(MODELS.items()):
        torch.manual_seed(seed)
        files[name] = save_model(folder / f"{name}.pt", build_pfnet(config))
    return files


@pytest.fixture(scope="module")
def maps() -> MapBatch:
    # Two walls maps of 100 x 120 and 90 x 110 pixels at the training data's 2 cm.
    return example_maps(batch=2, height=100, width=120, resolution=0.02)


@pytest.fixture(scope="module", params=list(MODELS))
def exported(request, maps, model_files, tmp_path_factory):
    """(name, eager model, path of its export)."""
    name = request.param
    model, _ = load_model(model_files[name])
    path = tmp_path_factory.mktemp("export") / f"{name}.pt"
    assert export_observation_model(model, maps, path, source=str(model_files[name])) == path
    return name, model, path


def _eager(bound, states, observation, grad: bool) -> torch.Tensor:
    """The eager model as a filter uses it (``observation_model(maps)``): with grad on
    the torch path, without it the fast variant's numba kernel. A bound model keeps
    the fast variant's feature volume, so each is bound once per test."""
    with torch.set_grad_enabled(grad):
        return bound(states, observation).detach()


def _call(module, maps, states, observation) -> torch.Tensor:
    with torch.no_grad():
        return module(maps.map, maps.size, maps.resolution, maps.origin, states, observation)


def test_export_matches_eager_for_any_particle_count(exported, maps):
    name, model, path = exported
    module = torch.jit.load(str(path))  # plain TorchScript: no pfnets class involved
    torch_path, numba_path = model.observation_model(maps), model.observation_model(maps)
    with torch.no_grad():
        features, frame = module.map_features(maps.map, maps.size, maps.resolution, maps.origin)
    gen = torch.Generator().manual_seed(3)
    for particles in (50, 7):
        states, observation = example_inputs(model, maps, particles, gen)
        got = _call(module, maps, states, observation)
        assert got.shape == (2, particles)
        ref = _eager(torch_path, states, observation, grad=True)
        assert (got - ref).abs().max().item() < ATOL, (name, particles)
        # The numba kernel (fast variant, no grad) agrees too, up to its rounding.
        assert (got - _eager(numba_path, states, observation, grad=False)).abs().max() < ATOL
        # Not a constant: particles at different poses get different likelihoods.
        assert (got.max() - got.min()).item() > 1e-2
        # Two steps (map features once, then per step) equal the one call.
        with torch.no_grad():
            stepped = module.log_likelihood(features, frame, states, observation)
        assert (stepped - ref).abs().max().item() < ATOL
    # The library's own check (one more eager run and a fresh load), on the last inputs.
    assert check_export(model, path, maps, states, observation) < ATOL


def test_export_takes_another_batch_size_and_map(exported):
    # One element, a 70 x 140 map at 2.5 cm: none of the example's shapes (the fast
    # variant's lattice is 70 cells wide here, 64 for the fixture's maps, 48 in its trace).
    name, model, path = exported
    module = torch.jit.load(str(path))
    one = example_maps(batch=1, height=70, width=140, resolution=0.025)
    states, observation = example_inputs(model, one, 5, torch.Generator().manual_seed(4))
    got = _call(module, one, states, observation)
    ref = _eager(model.observation_model(one), states, observation, grad=True)
    assert got.shape == (1, 5) and (got - ref).abs().max().item() < ATOL


def test_export_metadata(exported, maps):
    name, model, path = exported
    meta = load_metadata(path)
    sidecar = json.loads(path.with_name(path.name + ".json").read_text())
    assert meta == sidecar == json.loads(torch.jit.load(str(path)).metadata())
    assert meta["model"]["variant"] == MODELS[name][1]
    assert meta["model"]["sensor"] == model.config.sensor
    assert meta["image_size"] == 56 and meta["map_resolution_m"]["example"] == [0.02]
    assert meta["inputs"]["observation"].startswith(f"(B, {model.config.observation_channels}, ")
    # Written atomically: no temporary file left beside it.
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name, path.name + ".json"]
    extra = {METADATA_FILE: ""}
    torch.jit.load(str(path), _extra_files=extra)
    assert json.loads(extra[METADATA_FILE]) == meta


def test_bad_inputs_give_clear_errors(exported, maps):
    name, model, path = exported
    module = torch.jit.load(str(path))
    states, observation = example_inputs(model, maps, 4)
    # The scripted checks raise the eager ones' types (named in the TorchScript error).
    with pytest.raises(torch.jit.Error, match=r"ShapeError: expected observation .* = \(2, \d, 56"):
        _call(module, maps, states, observation[:, :, :50])
    with pytest.raises(torch.jit.Error, match=r"states .* = \(2, \*, 3\), got \(1, 4, 3\)"):
        _call(module, maps, states[:1], observation)
    with pytest.raises(torch.jit.Error, match="InputTypeError: expected an integer map_size"):
        bad = MapBatch(maps.map, maps.size.float(), maps.resolution, maps.origin)
        _call(module, bad, states, observation)


def test_unsupported_exports_are_refused(tmp_path, maps):
    model = build_pfnet(sensor="depth")
    with pytest.raises(ConfigError, match=r"m\.onnx is named as onnx \(\.onnx\), but --format"):
        export_observation_model(model, maps, tmp_path / "m.onnx", format="torchscript")
    with pytest.raises(ConfigError, match=r"m\.pt is named as torchscript"):
        export_observation_model(model, maps, tmp_path / "m.pt", format="onnx")
    with pytest.raises(ConfigError, match="no .pt or .onnx suffix; pass --format"):
        export_observation_model(model, maps, tmp_path / "m.bin")
    with pytest.raises(PfnetsError, match="sensor 'lidar' cannot be exported"):
        export_observation_model(build_pfnet(sensor="lidar"), maps, tmp_path / "l.pt")
    two = build_pfnet(sensor="depth", map_mode="walls+doors")
    with pytest.raises(PfnetsError, match="2 map channels"):
        export_observation_model(two, maps, tmp_path / "d.pt")
    assert list(tmp_path.iterdir()) == []


def test_export_main_writes_and_checks(tmp_path, model_files):
    out = tmp_path / "rgb.pt"
    summary = export_main(str(model_files["rgb"]), str(out), check=True, particles=20)
    assert summary["path"] == str(out) and summary["variant"] == "faithful"
    assert summary["sensor"] == "rgb" and load_metadata(out)["source"] == str(model_files["rgb"])
    assert summary["format"] == "torchscript"
    assert set(summary["max_abs_diff"]) == {20, 7}
    assert max(summary["max_abs_diff"].values()) < ATOL


def test_format_follows_the_suffix_unless_given():
    assert (
        export_format("a/rgb.pt") == "torchscript" and export_format("rgb.ts.pt") == "torchscript"
    )
    assert export_format("rgb.ONNX") == "onnx"
    assert export_format("rgb.bin", "onnx") == "onnx"  # no suffix of either: as told
    with pytest.raises(ConfigError, match="expected one of"):
        export_format("rgb.pt", "tflite")


def test_cli_refuses_a_contradicting_suffix(tmp_path, capsys, model_files):
    out = tmp_path / "rgb.onnx"
    model = str(model_files["rgb"])
    code = cli_main(["export", "--model", model, "--out", str(out), "--format", "torchscript"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "is named as onnx" in err
    assert list(tmp_path.iterdir()) == []  # never a file of one format under the other's name


# ------------------------------------------------------------------------------- ONNX
@pytest.fixture(scope="module", params=list(MODELS))
def onnx_exported(request, maps, model_files, tmp_path_factory):
    """(name, eager model, path of its ONNX export)."""
    pytest.importorskip("onnxruntime")
    name = request.param
    model, _ = load_model(model_files[name])
    path = tmp_path_factory.mktemp("onnx") / f"{name}.onnx"
    assert export_observation_model(model, maps, path, source=str(model_files[name])) == path
    return name, model, path


def test_onnx_matches_eager_for_other_particle_counts_batches_and_maps(onnx_exported, maps):
    import onnxruntime

    name, model, path = onnx_exported
    gen = torch.Generator().manual_seed(5)
    one = example_maps(batch=1, height=70, width=140, resolution=0.025)
    for batch, particles in ((maps, 50), (maps, 7), (one, 5)):
        states, observation = example_inputs(model, batch, particles, gen)
        assert check_export(model, path, batch, states, observation, ONNX_ATOL) < ONNX_ATOL
    # The graph alone, as a robot runs it: onnxruntime on the features of map_features.
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["features", "frame", "states", "observation"]
    features, frame = map_features(model, one)
    feed = {"features": features.numpy(), "frame": frame.numpy()}
    feed |= {"states": states.numpy(), "observation": observation.numpy()}
    got = torch.from_numpy(session.run(None, feed)[0])
    ref = model.observation_model(one)(states, observation).detach()
    assert got.shape == (1, 5) and (got - ref).abs().max().item() < ONNX_ATOL
    assert (got.max() - got.min()).item() > 1e-2  # not a constant


def test_onnx_metadata(onnx_exported):
    name, model, path = onnx_exported
    meta = load_metadata(path)
    assert meta == json.loads(path.with_name(path.name + ".json").read_text())
    assert meta["file_format"] == "onnx" and meta["model"]["variant"] == MODELS[name][1]
    assert meta["graph"].startswith("(features, frame, states, observation)")
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name, path.name + ".json"]
