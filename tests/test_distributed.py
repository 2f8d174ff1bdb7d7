"""Data-parallel training: 2 gloo ranks on the CPU keep identical learners whose averaged
gradient is the single-process gradient of the concatenated batch; launcher errors are
one CLI line; a torchrun smoke run writes one run folder that a 1-process run resumes.

The learner checks run in one ``torch.multiprocessing`` spawn of 2 ranks (ToyVecEnv, no
physics); each rank saves what it saw and the tests compare the two files.
"""

from __future__ import annotations

import copy
import csv
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from magwarp.cli.app import main

from magwarp.rl import PPO, EmpiricalNormalizer, MiniBatch, OnPolicyRunner, PPOConfig, ToyVecEnv
from magwarp.rl.distributed import (
    DistributedError,
    backend_for,
    init_distributed,
    launch_info,
    rank_seed,
)

REPO = Path(__file__).resolve().parent.parent
WORLD = 2
SMALL = dict(actor_hidden=(32, 32), critic_hidden=(32, 32), estimator_hidden=(32,))
LAUNCH = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
NORM_ROWS = ((7, 13), (20, 4))  # rows per rank of the two normalizer batches


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _flat(tensors) -> torch.Tensor:
    return torch.cat([t.detach().reshape(-1).to(torch.float64) for t in tensors])


def _state(policy) -> torch.Tensor:
    return _flat([*policy.parameters(), *policy.buffers()])


def _grads(policy) -> torch.Tensor:
    nets = [*policy.actor_critic.parameters(), *policy.estimator.parameters()]
    return _flat([p.grad for p in nets])


def _gradients(alg: PPO, mb: MiniBatch) -> None:
    _, count = alg.ppo_gradients(mb)
    alg.estimator_gradients(mb, count)


def _concat(batches: list[MiniBatch]) -> MiniBatch:
    names = MiniBatch.__dataclass_fields__
    parts = {k: [getattr(b, k) for b in batches] for k in names}
    return MiniBatch(**{k: None if v[0] is None else torch.cat(v) for k, v in parts.items()})


def _norm_batch(rank: int, i: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(100 * rank + i)
    x = torch.randn(NORM_ROWS[i][rank], 5, generator=g, dtype=torch.float64)
    return x * (1.0 + 2.0 * rank) + 3.0 * rank - i  # other mean and scale per rank


def _worker(rank: int, port: int, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
        WORLD_SIZE=str(WORLD), LOCAL_RANK=str(rank),
    )  # fmt: skip
    torch.set_num_threads(1)
    comm = init_distributed("cpu", timeout_s=120)
    res: dict = {}
    try:
        # 1. learning: different envs per rank, one learner
        env = ToyVecEnv(num_worlds=16, seed=rank_seed(5, rank), fail_error=100.0)
        cfg = PPOConfig(num_steps_per_env=8, num_learning_epochs=2, num_mini_batches=2, **SMALL)
        runner = OnPolicyRunner(env, cfg, seed=rank_seed(3, rank), comm=comm)
        res["initial"] = _state(runner.policy)
        hist = runner.learn(0, 4)
        res["final"] = _state(runner.policy)
        res["lr"] = [h["ppo/lr"] for h in hist]
        res["episodes"] = [h["episodes"] for h in hist]
        res["total_steps"] = runner.total_steps
        res["env_obs"] = env.obs.clone()
        res["norm_count"] = float(runner.policy.obs_normalizer.count)

        # 2. the averaged gradient of one mini-batch per rank (other estimator masks)
        cfg2 = PPOConfig(
            num_steps_per_env=6, advantage_normalization="minibatch", schedule="fixed", **SMALL
        )
        env2 = ToyVecEnv(num_worlds=8, seed=rank_seed(11, rank))
        runner2 = OnPolicyRunner(env2, cfg2, seed=rank_seed(7, rank), comm=comm)
        runner2.learn(0, 1)
        mb = next(runner2.storage.mini_batches(2, 1, torch.Generator().manual_seed(rank)))
        mb.estimator_mask[: 3 + 5 * rank] = 0.0
        reference = copy.deepcopy(runner2.policy)
        local = copy.deepcopy(runner2.policy)
        _gradients(runner2.alg, mb)
        res["grad"] = _grads(runner2.policy)
        gathered: list = [None] * WORLD
        dist.all_gather_object(gathered, mb)
        if rank == 0:
            gen = torch.Generator()
            _gradients(PPO(reference, cfg2, gen), _concat(gathered))
            res["grad_concat"] = _grads(reference)
            _gradients(PPO(local, cfg2, gen), mb)
            res["grad_local"] = _grads(local)

        # 3. normalizer statistics merged over ranks of unequal batch sizes
        norm = EmpiricalNormalizer(5)
        norm.all_reduce = comm.all_reduce_sum_
        batches: list = [None] * WORLD
        for i in range(2):
            x = _norm_batch(rank, i)
            norm.update(x)
            dist.all_gather_object(batches, x)
            if rank == 0:
                ref = EmpiricalNormalizer(5)
                for j in range(i + 1):
                    ref.update(torch.cat([_norm_batch(r, j) for r in range(WORLD)]))
                res[f"norm_ref{i}"] = ref.stats()
            res[f"norm{i}"] = norm.stats()
        torch.save(res, Path(out) / f"rank{rank}.pt")
    finally:
        comm.close()


@pytest.fixture(scope="module")
def ranks(tmp_path_factory) -> list[dict]:
    out = tmp_path_factory.mktemp("dist")
    mp.spawn(_worker, args=(_free_port(), str(out)), nprocs=WORLD, join=True)
    return [torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(WORLD)]


# ---------------------------------------------------------------------- learner


def test_parameters_stay_identical_across_ranks(ranks):
    r0, r1 = ranks
    # the ranks saw different worlds, and the weights moved...
    assert not torch.equal(r0["env_obs"], r1["env_obs"])
    assert (r0["final"] - r0["initial"]).abs().max() > 1e-3
    # ...but every weight, normalizer statistic and learning rate stayed the same
    assert torch.equal(r0["initial"], r1["initial"])
    assert torch.equal(r0["final"], r1["final"])
    assert r0["lr"] == r1["lr"]


def test_statistics_cover_every_rank(ranks):
    r0, r1 = ranks
    steps = 4 * 8 * 16 * WORLD  # iterations x steps x worlds per rank x ranks
    assert r0["total_steps"] == r1["total_steps"] == steps
    # ToyVecEnv episodes last 12 steps: 16 worlds x 2 ranks end one at iterations 1, 2
    assert r0["episodes"] == r1["episodes"] == [0, 32, 32, 0]
    # the normalizer counted both ranks' samples
    assert r0["norm_count"] == r1["norm_count"] == steps


def test_averaged_gradient_is_the_concatenated_batch_gradient(ranks):
    r0, r1 = ranks
    assert torch.equal(r0["grad"], r1["grad"])
    scale = float(r0["grad_concat"].abs().max())
    # float32 sums in another order: equal to ~1e-7 of the largest component
    torch.testing.assert_close(r0["grad"], r0["grad_concat"], rtol=1e-4, atol=1e-5 * scale)
    # the check has teeth: rank 0's own mini-batch alone gives another gradient
    assert (r0["grad_local"] - r0["grad_concat"]).abs().max() > 1e-2 * scale


def test_normalizer_merges_every_rank_like_one_batch(ranks):
    for i in range(2):
        ref = ranks[0][f"norm_ref{i}"]
        for r in ranks:
            for got, want in zip(r[f"norm{i}"], ref, strict=True):
                torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    assert float(ranks[0]["norm1"][0]) == sum(sum(rows) for rows in NORM_ROWS)


# ---------------------------------------------------------------------- launcher errors


def test_launch_info_needs_the_launcher_variables():
    with pytest.raises(DistributedError, match="torchrun"):
        launch_info({})
    env = dict(RANK="1", WORLD_SIZE="2", LOCAL_RANK="1", MASTER_ADDR="h", MASTER_PORT="1")
    assert launch_info(env) == (1, 2, 1)
    with pytest.raises(DistributedError, match="invalid"):
        launch_info({**env, "RANK": "2"})
    with pytest.raises(DistributedError, match="integers"):
        launch_info({**env, "RANK": "x"})


def test_backend_follows_the_device():
    assert backend_for("cpu") == "gloo" and backend_for("cuda") == "nccl"
    with pytest.raises(DistributedError, match="LOCAL_RANK"):
        backend_for("cuda:1")
    assert rank_seed(5, 0) == 5 and rank_seed(5, 1) != rank_seed(6, 0)


def test_cli_distributed_without_torchrun_is_one_line(monkeypatch, tmp_path, capsys):
    for k in LAUNCH:
        monkeypatch.delenv(k, raising=False)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["train", "--distributed", "--preset", "smoke", "--device", "cpu", "--out", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("magwarp: error: --distributed: RANK") and "torchrun" in err[-1]
    assert not out.exists()


# ---------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_torchrun_smoke_run_and_single_process_resume(tmp_path):
    out = tmp_path / "dist"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone",
        f"--nproc_per_node={WORLD}", "-m", "magwarp.cli", "train", "--distributed",
        "--preset", "smoke", "--device", "cpu", "--iterations", "2", "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # rank 0 alone reports and writes
    assert proc.stdout.count("stopped at iteration 2") == 1, proc.stdout
    names = sorted(p.name for p in (out / "checkpoints").glob("*.pt"))
    assert names == ["iter_000002.pt", "last.pt"]
    with (out / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert int(rows[1]["episodes"]) == 4 * WORLD  # 10-step episodes: every world of both ranks
    ckpt = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["extra"]["world_size"] == WORLD and ckpt["extra"]["num_worlds"] == 4
    assert ckpt["total_steps"] == 2 * 8 * 4 * WORLD
    # another world size: one process continues from the 2-rank checkpoint
    main(["train", "--resume", str(out / "checkpoints" / "last.pt"), "--iterations", "3"])
    last = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert last["iteration"] == 3 and last["extra"]["world_size"] == 1
    assert last["total_steps"] == 2 * 8 * 4 * WORLD + 8 * 4
