"""Training on several processes: two CPU ranks of batch 12 take the step of one process of 24.

Two processes (gloo on localhost, one thread each) are started the way torchrun
starts them (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT) and call
:func:`pfnets.training.train`; the result is compared with one process of batch
24 on the same 24 trajectories. The equivalence needs the same draws per
trajectory: ``trajectory_seeds=true`` draws each initial belief from (seed,
epoch, item), and the paper's recipe makes no other draw (no transition noise,
no resampling, ``pose_mse``), so the loss is a deterministic function of the
weights and the trajectories, whichever rank reads them.

How the step is compared. RMSprop's first step moves every parameter by
``lr * g / (sqrt((1 - alpha) g^2) + eps)``: about ``lr / sqrt(1 - alpha)`` against
the sign of its gradient g, whatever |g|. So the parameters alone would not show
a wrong gradient scale (a sum instead of a mean), and an element whose gradient is
zero in exact arithmetic (the observation model's output bias: the weights are
normalized) gets a full step in the direction of its rounding noise. The test
therefore compares the gradient the step took, read back from the optimizer's
``square_avg`` (= (1 - alpha) g^2) and the direction of the update, within
``GRAD_RTOL`` of the largest gradient (float32 summation order alone, e.g. one
thread against two, moves it by ~6e-5 of the largest in a layer), and the
parameters within ``PARAM_RTOL`` of the update size wherever the gradient is
resolved (above ``RESOLVED`` of the largest, ten times the gradient tolerance).
A control run of batch 12 alone (rank 0's share without the other's gradient)
must fail both comparisons by far.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from torch import Tensor, nn

from pfnets.errors import ConfigError, PfnetsError
from pfnets.localization import PFNetConfig
from pfnets.training import TrainConfig, build_model, train
from pfnets.training import distributed as dist_mod
from pfnets.training.loop import _EpochSampler

#: Gradients: max |g_2x12 - g_24| <= GRAD_RTOL * max |g_24| (measured: 1.3e-5).
GRAD_RTOL = 1e-4
#: Elements whose |g_24| exceeds RESOLVED * max |g_24| have a sign that rounding cannot flip.
RESOLVED = 1e-3
#: Parameters there: max |p_2x12 - p_24| <= PARAM_RTOL * the update size (measured: ~5e-6,
#: a fraction of one float32 ulp of the weights).
PARAM_RTOL = 1e-4
WORKER_TIMEOUT_S = 240


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """24 depth trajectories of 2 steps in two houses: one BPTT segment, one step a batch."""
    from pfnets.data.config import SplitConfig, preset
    from pfnets.data.generate import generate_dataset

    root = tmp_path_factory.mktemp("distributed-data")
    config = replace(
        preset("tiny"),
        sensors=("depth",),
        train=SplitConfig(2, 24, 2),
        valid=SplitConfig(1, 2, 2),
        test=SplitConfig(1, 1, 2),
    )
    generate_dataset(root, config, seed=21, progress=False)
    return root


def tiny(data: Path, batch: int, **changes) -> TrainConfig:
    """The smallest PF-net of the tests, one epoch, per-trajectory seeds, on the CPU."""
    base = TrainConfig(
        model=PFNetConfig(sensor="depth", observation_width=0.25),
        data=str(data),
        epochs=1,
        batch_size=batch,
        particles=4,
        bptt_steps=2,
        lr=1e-3,
        workers=0,
        seed=3,
        trajectory_seeds=True,
        device="cpu",
        max_valid_batches=1,
        distributed="off",
    )
    return replace(base, **changes)


@contextmanager
def one_thread() -> Iterator[None]:
    """Like the workers: one thread (and the same float32 summation order)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="module")
def single(data, tmp_path_factory) -> dict[str, Path]:
    """One process: batch 24 (the reference) and batch 12 alone (the control)."""
    root = tmp_path_factory.mktemp("single")
    runs = {"24": root / "b24", "12": root / "b12"}
    with one_thread():
        train(tiny(data, 24), runs["24"], progress=False)
        train(tiny(data, 12, max_batches=1), runs["12"], progress=False)
    return runs


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _collectives(ranks: dist_mod.Ranks) -> dict[str, object]:
    """The collectives on hand-made values; returns what each rank saw."""
    r = ranks.rank
    out: dict[str, object] = {}
    # Gradients: present on both ranks, on rank 1 only, nowhere; one channels-last.
    m = nn.Module()
    m.both = nn.Parameter(torch.zeros(3))
    m.one = nn.Parameter(torch.zeros(2))
    m.none = nn.Parameter(torch.zeros(2))
    m.cl = nn.Parameter(torch.zeros(2, 3, 4, 5).to(memory_format=torch.channels_last))
    m.both.grad = torch.full((3,), float(r + 1))
    if r == 1:
        m.one.grad = torch.full((2,), 4.0)
    if r == 1:  # as autograd would give it: in the parameter's layout
        m.cl.grad = (torch.arange(120.0).reshape(2, 3, 4, 5) * 2).to(
            memory_format=torch.channels_last
        )
    ranks.average_gradients(m)
    out["both"], out["one"], out["none"] = m.both.grad, m.one.grad, m.none.grad
    out["cl"] = m.cl.grad
    out["cl_layout"] = m.cl.grad.is_contiguous(memory_format=torch.channels_last)
    # Weights out of step are caught; the broadcast puts them in step.
    w = nn.Linear(3, 2)
    with torch.no_grad():
        w.weight.fill_(float(r))
    try:
        ranks.check_in_sync(w)
        out["caught"] = ""
    except RuntimeError as e:
        out["caught"] = str(e)
    ranks.broadcast_module(w)
    ranks.check_in_sync(w)
    out["broadcast"] = w.weight.detach().clone()
    # Rank 0's value (or error) reaches every rank; a flag of one rank reaches all.
    out["from_main"] = ranks.from_main(lambda: f"from rank {ranks.rank}")

    def fail() -> None:
        raise ConfigError("resume: no checkpoint at nowhere")

    try:
        ranks.from_main(fail)
    except PfnetsError as e:
        out["error"] = (isinstance(e, ValueError), str(e))
    out["any"] = ranks.any(r == 1, False)
    out["mean"] = ranks.mean([float(r)])
    return out


def _worker(rank: int, world_size: int, port: int, data: Path, root: Path) -> None:
    """One rank, started as torchrun would start it."""
    os.environ.update(
        RANK=str(rank),
        WORLD_SIZE=str(world_size),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    torch.set_num_threads(1)
    ranks = dist_mod.setup("auto")
    try:
        torch.save(_collectives(ranks), root / f"collectives-{rank}.pt")
        # Each rank names its own directory, so that a write by rank 1 would show.
        summary = train(tiny(data, 12, distributed="auto"), root / f"run-{rank}", progress=False)
        (root / f"summary-{rank}.json").write_text(json.dumps(summary))
    finally:
        ranks.close()


@pytest.fixture(scope="module")
def two_ranks(data, tmp_path_factory) -> Path:
    """Two spawned CPU ranks of batch 12 (gloo on a free localhost port)."""
    root = tmp_path_factory.mktemp("two-ranks")
    ctx = torch.multiprocessing.start_processes(
        _worker,
        args=(2, _free_port(), data, root),
        nprocs=2,
        join=False,
        start_method="spawn",
    )
    deadline = time.monotonic() + WORKER_TIMEOUT_S
    while not ctx.join(timeout=2):  # raises if a rank failed, with its traceback
        if time.monotonic() > deadline:
            for p in ctx.processes:
                p.kill()
            pytest.fail(f"the two ranks did not finish in {WORKER_TIMEOUT_S} s")
    return root


def _initial_weights(config: TrainConfig) -> dict[str, Tensor]:
    torch.manual_seed(config.seed)
    return dict(build_model(config).named_parameters())


def _step(run: Path, p0: dict[str, Tensor], alpha: float) -> tuple[Tensor, Tensor]:
    """(parameters after the run's one step, the gradient it took), both flat.

    RMSprop's first step leaves square_avg = (1 - alpha) g^2 and moves each
    parameter against g, which gives g back, sign included.
    """
    ck = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert ck["global_step"] == 1
    params, grads = [], []
    for i, (name, before) in enumerate(p0.items()):
        after = ck["model"][name]
        state = ck["optimizer"]["state"].get(i)
        v = state["square_avg"] if state is not None else torch.zeros_like(after)
        params.append(after.flatten())
        grads.append((torch.sign(before.detach() - after) * (v / (1 - alpha)).sqrt()).flatten())
    return torch.cat(params), torch.cat(grads)


def _compare(run: Path, reference: Path, config: TrainConfig) -> dict[str, float]:
    """How far ``run``'s step is from ``reference``'s (see the module docstring)."""
    p0 = _initial_weights(config)
    start = torch.cat([p.detach().flatten() for p in p0.values()])
    p_ref, g_ref = _step(reference, p0, config.rmsprop_decay)
    p_run, g_run = _step(run, p0, config.rmsprop_decay)
    resolved = g_ref.abs() > RESOLVED * g_ref.abs().max()
    update = (p_ref - start).abs().max()
    return {
        "grad": float((g_run - g_ref).abs().max() / g_ref.abs().max()),
        "param": float((p_run - p_ref)[resolved].abs().max() / update),
        "update": float(update),
        "moved": float(((p_ref - start) != 0).float().mean()),
        "resolved": float(resolved.float().mean()),
    }


def test_rank_shares_are_disjoint_and_cover_the_epoch():
    houses = [i % 5 for i in range(83)]
    for group, batch, world in [(0, 4, 3), (2, 4, 2), (3, 6, 4)]:
        g = batch * world
        n_batches = 83 // g
        kw = {"houses": houses if group else None, "group": group}
        for start in (0, 1):  # a fresh epoch, and one resumed after a global batch
            whole = _EpochSampler(83, 5, 2, start * g, n_batches * g, **kw).order
            shares = [
                _EpochSampler(83, 5, 2, start * g, n_batches * g, **kw, batch_size=batch,
                              rank=r, world_size=world).order
                for r in range(world)
            ]  # fmt: skip
            assert all(len(s) == len(whole) // world for s in shares)
            assert len(set().union(*shares)) == sum(len(s) for s in shares)  # disjoint
            assert sorted(i for s in shares for i in s) == sorted(whole)  # cover the epoch
            for j in range(len(whole) // g):  # global batch j = the ranks' j-th batches
                parts = [i for s in shares for i in s[j * batch : (j + 1) * batch]]
                assert parts == whole[j * g : (j + 1) * g]
            if group:  # every rank's batch is made of whole runs of one house
                for s in shares:
                    for k in range(0, len(s), group):
                        assert len({houses[i] for i in s[k : k + group]}) == 1
    with pytest.raises(ValueError, match="rank 2 out of range"):
        dist_mod.rank_share(list(range(8)), 2, 2, 2)


def test_collectives_average_gradients_and_keep_ranks_in_step(two_ranks):
    seen = [torch.load(two_ranks / f"collectives-{r}.pt", weights_only=False) for r in (0, 1)]
    for r, out in enumerate(seen):
        assert torch.equal(out["both"], torch.full((3,), 1.5))  # (1 + 2) / 2
        assert torch.equal(out["one"], torch.full((2,), 2.0))  # (0 + 4) / 2: missing is zero
        assert out["none"] is None  # missing everywhere: the optimizer skips it
        assert torch.equal(out["cl"], torch.arange(120.0).reshape(2, 3, 4, 5))
        assert out["cl_layout"], r  # also where rank 0 had no gradient to copy into
        assert "rank 1's weights differ from rank 0's (first: weight)" in out["caught"]
        assert torch.equal(out["broadcast"], torch.zeros(2, 3))  # rank 0's
        assert out["from_main"] == "from rank 0"
        assert out["error"] == (True, "resume: no checkpoint at nowhere")
        assert out["any"] == (True, False)
        assert out["mean"] == [0.5]


def test_two_ranks_of_12_take_the_step_of_one_process_of_24(two_ranks, single, data):
    config = tiny(data, 24)
    d = _compare(two_ranks / "run-0", single["24"], config)
    print(f"\n2 ranks x 12 vs 1 x 24: {d}")
    # The step is not trivial: every parameter moved by about lr / sqrt(1 - alpha).
    assert d["update"] == pytest.approx(config.lr / (1 - config.rmsprop_decay) ** 0.5, rel=1e-3)
    assert d["moved"] > 0.95 and d["resolved"] > 0.1
    assert d["grad"] <= GRAD_RTOL
    assert d["param"] <= PARAM_RTOL
    # The control: rank 0's 12 trajectories alone take another step.
    control = _compare(single["12"], single["24"], config)
    print(f"1 x 12 (rank 0's share alone) vs 1 x 24: {control}")
    assert control["grad"] > 100 * GRAD_RTOL and control["param"] > 1.0
    # The logs are those of the global batch: the same losses as the single process.
    summaries = [json.loads((two_ranks / f"summary-{r}.json").read_text()) for r in (0, 1)]
    for s in summaries:
        assert s["global_step"] == 1 and s["finished"]
    ref = torch.load(single["24"] / "checkpoint.pt", weights_only=False)
    for key in ("train_loss", "valid_loss", "valid_rmse_cm"):
        for s in summaries:
            assert s["epochs"][0][key] == pytest.approx(ref["epochs"][0][key], rel=1e-5), key


def test_only_rank_0_writes_and_a_resume_needs_as_many_ranks(two_ranks, data):
    assert not (two_ranks / "run-1").exists()
    run = two_ranks / "run-0"
    for name in ("checkpoint.pt", "model.pt", "log.csv", "epochs.csv", "config.json"):
        assert (run / name).exists(), name
    layout = json.loads((run / dist_mod.LAYOUT_FILE).read_text())
    assert layout == {
        "world_size": 2,
        "batch_size_per_rank": 12,
        "global_batch_size": 24,
        "backend": "gloo",
    }
    with pytest.raises(ValueError, match=r"trained on 2 rank\(s\); resume it on 2, not 1"):
        train(tiny(data, 12), run, resume=True, progress=False)


def test_distributed_settings():
    assert not dist_mod.wanted("auto", {})
    assert not dist_mod.wanted("auto", {"WORLD_SIZE": "1"})
    assert dist_mod.wanted("auto", {"WORLD_SIZE": "2"})
    assert not dist_mod.wanted("off", {"WORLD_SIZE": "2"})
    assert dist_mod.wanted("on", {})
    with pytest.raises(ValueError, match="distributed must be one of"):
        TrainConfig(distributed="yes")
    if not any(k in os.environ for k in ("RANK", "MASTER_ADDR")):
        with pytest.raises(ValueError, match="launch with torchrun"):
            dist_mod.setup("on")


@pytest.mark.skipif(
    not os.environ.get("PFNETS_TEST_TORCHRUN"), reason="set PFNETS_TEST_TORCHRUN=1 (~30 s)"
)
def test_torchrun_cli_takes_the_same_step(single, data, tmp_path):
    """The documented command line: torchrun -m pfnets.cli train, two CPU ranks."""
    out = tmp_path / "torchrun"
    args = [
        "model.sensor=depth", "model.observation_width=0.25", "epochs=1", "batch_size=12",
        "particles=4", "bptt_steps=2", "lr=1e-3", "workers=0", "seed=3",
        "trajectory_seeds=true", "device=cpu", "max_valid_batches=1",
    ]  # fmt: skip
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
        "--monitor-interval=0.2", "-m", "pfnets.cli", "train", "--data", str(data),
        "--out", str(out), "--quiet", "--json", *args,
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    d = _compare(out, single["24"], tiny(data, 24))
    assert d["grad"] <= GRAD_RTOL and d["param"] <= PARAM_RTOL
