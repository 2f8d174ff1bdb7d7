"""scripts/gpu_train.sh, run with stand-ins for python and nvidia-smi (no GPU needed): what one
bounded GPU call resumes from, which commands it runs and which files it brings back."""

from __future__ import annotations

import os
import shutil
import subprocess
import tarfile
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "gpu_train.sh"

# The stand-in python logs its arguments; "train" leaves last.pt holding the next iteration,
# the checkpoint reader prints that number, "eval" writes its --json file.
FAKE_PYTHON = r"""#!/usr/bin/env bash
echo "$*" >> "$CALLS"
case "$*" in
  *"-m pip"*) exit 0 ;;
  *"torch.load"*) cat "${@: -1}" 2>/dev/null || exit 1 ;;
  *"magwarp.cli train"*)
    out=""; prev=""
    for a in "$@"; do [ "$prev" = "--out" ] && out=$a; prev=$a; done
    mkdir -p "$out/checkpoints"; echo 57 > "$out/checkpoints/last.pt"
    for k in ${FAKE_CKPTS:-}; do truncate -s 6M "$out/checkpoints/$k"; done
    echo "iteration,phase" > "$out/metrics.csv"; echo "it 56" ;;
  *"magwarp.cli eval"*)
    prev=""; for a in "$@"; do [ "$prev" = "--json" ] && echo '{}' > "$a"; prev=$a; done ;;
esac
"""


def _carry_run(tmp_path: Path, cache: Path, name: str, next_iteration: int) -> None:
    """cache/run_NAME.tgz: a run folder whose last.pt holds the iteration it would run next."""
    run = tmp_path / "carried" / f"run_{name}"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_text(f"{next_iteration}\n")
    cache.mkdir(exist_ok=True)
    with tarfile.open(cache / f"run_{name}.tgz", "w:gz") as tar:
        tar.add(run, arcname=run.name)


def _fake_bin(tmp_path: Path) -> Path:
    """The stand-in python and nvidia-smi, in a folder to put first on PATH."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    (bin_dir / "python").write_text(FAKE_PYTHON)
    (bin_dir / "nvidia-smi").write_text("#!/usr/bin/env bash\necho FAKE GPU\n")
    for f in bin_dir.iterdir():
        f.chmod(0o755)
    return bin_dir


@pytest.fixture
def call(tmp_path):
    bin_dir = _fake_bin(tmp_path)
    name = f"pytest{uuid.uuid4().hex[:8]}"
    calls = tmp_path / "calls.log"

    def run(cache: Path, **env: str) -> tuple[Path, list[str]]:
        out = tmp_path / "out"
        full = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "CALLS": str(calls),
                "OUT": str(out), "NAME": name, "CACHE": str(cache),
                "WARP_CACHE_PATH": str(tmp_path / "warpcache"), **env}  # fmt: skip
        subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env=full, check=True,
                       capture_output=True, text=True)  # fmt: skip
        return out, calls.read_text().splitlines()

    run.name = name
    yield run
    shutil.rmtree(f"/tmp/run_{name}", ignore_errors=True)


def test_fresh_call_trains_the_preset_and_evaluates_two_conditions(call, tmp_path):
    ckpts = "iter_000020.pt iter_000040.pt iter_000060.pt"
    out, calls = call(tmp_path / "no_cache", EVAL_EPISODES="5", EVAL_EXTRA="--theta 0",
                      EVAL_EXTRA2="--theta 0 --set adhesion.f0=0", FAKE_CKPTS=ckpts,
                      KEEP=f"{ckpts} iter_000080.pt", KEEP_MIB="13")  # fmt: skip
    assert (out / "iterations.txt").read_text().splitlines() == [
        f"run {call.name}: starts at iteration 0", f"run {call.name}: ends at iteration 57",
        "not brought back (over KEEP_MIB): iter_000020.pt"]  # fmt: skip
    train = [c for c in calls if "magwarp.cli train" in c]
    assert len(train) == 1 and "--preset gpu" in train[0] and "--resume" not in train[0]
    evals = [c for c in calls if "magwarp.cli eval" in c]
    assert len(evals) == 2 and evals[1].endswith("--theta 0 --set adhesion.f0=0")
    assert "adhesion.f0" not in evals[0]
    files = {p.name for p in out.iterdir()}
    assert len(files) <= 8  # what one device call brings back
    assert {f"eval_{call.name}.json", f"eval_{call.name}_2.json", f"run_{call.name}.tgz",
            "warpcache.tgz", "iterations.txt"} <= files  # fmt: skip
    assert (out / f"train_{call.name}.log").read_text().startswith("gpu: FAKE GPU")
    # the run folder carries last.pt alone; the newest KEEP checkpoints that fit come apart
    with tarfile.open(out / f"run_{call.name}.tgz") as tar:
        assert not any("iter_" in n for n in tar.getnames())
    with tarfile.open(out / f"keep_{call.name}.tgz") as tar:
        assert sorted(n.rsplit("/", 1)[-1] for n in tar.getnames()) == [
            "iter_000040.pt", "iter_000060.pt"]  # fmt: skip
    assert all(p.stat().st_size < 16 * 2**20 for p in out.iterdir())


def test_resumed_call_starts_from_the_carried_checkpoint_and_slims_the_cache(call, tmp_path):
    cache = tmp_path / "cache"
    _carry_run(tmp_path, cache, call.name, 41)
    kernels = tmp_path / "kernels" / "1.19.0" / "wp_mod"
    kernels.mkdir(parents=True)
    for ext in ("sm90.cubin", "sm90.ptx", "cpp", "cpu.o", "meta"):
        (kernels / f"wp_mod.{ext}").write_text(ext)
    with tarfile.open(cache / "warpcache.tgz", "w:gz") as tar:
        tar.add(tmp_path / "kernels", arcname=".")
    out, calls = call(cache)
    assert (out / "iterations.txt").read_text().splitlines()[0].endswith("starts at iteration 41")
    train = [c for c in calls if "magwarp.cli train" in c]
    assert f"--resume /tmp/run_{call.name}/checkpoints/last.pt" in train[0]
    assert "--device cuda" in train[0]  # a run folder trained on the CPU moves to the GPU
    assert not any("magwarp.cli eval" in c for c in calls)  # EVAL_EPISODES unset
    with tarfile.open(out / "warpcache.tgz") as tar:
        kept = {m.name.rsplit("/", 1)[-1] for m in tar.getmembers() if m.isfile()}
    assert kept == {"wp_mod.sm90.cubin", "wp_mod.meta"}
    with tarfile.open(out / f"run_{call.name}.tgz") as tar:
        assert f"run_{call.name}/checkpoints/last.pt" in tar.getnames()


MANY = ROOT / "scripts" / "gpu_train_many.sh"


def _run_many(tmp_path: Path, runs: str, cache: Path, **env: str) -> subprocess.CompletedProcess:
    bin_dir = _fake_bin(tmp_path)
    full = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}",
            "CALLS": str(tmp_path / "calls.log"), "OUT": str(tmp_path / "out"), "RUNS": runs,
            "CACHE": str(cache), "WARP_CACHE_PATH": str(tmp_path / "warpcache"), **env}  # fmt: skip
    return subprocess.run(["bash", str(MANY)], cwd=ROOT, env=full, capture_output=True, text=True)


def test_many_trains_runs_side_by_side_and_brings_back_at_most_8_files(tmp_path):
    tag = uuid.uuid4().hex[:6]
    a, b = f"a{tag}", f"b{tag}"
    cache = tmp_path / "cache"
    _carry_run(tmp_path, cache, a, 30)
    try:
        keep = {f"KEEP_{b}": "iter_000575.pt"}
        r = _run_many(tmp_path, f"{a} 600 ; {b} 500 --no-probabilistic --checkpoint-every 25",
                      cache, FAKE_CKPTS="iter_000575.pt", **keep)  # fmt: skip
        assert r.returncode == 0, r.stderr
        calls = (tmp_path / "calls.log").read_text().splitlines()
        assert sum("-m pip" in c for c in calls) == 1  # one install for all the runs
        train = [c for c in calls if "magwarp.cli train" in c]
        train.sort(key=lambda c: f"run_{b}" in c)  # a's first
        assert len(train) == 2
        assert f"--resume /tmp/run_{a}/checkpoints/last.pt" in train[0]
        assert "--iterations 600" in train[0] and "--no-probabilistic" not in train[0]
        assert "--preset gpu" in train[1] and "--iterations 500" in train[1]
        assert train[1].endswith("--no-probabilistic --checkpoint-every 25")
        out = tmp_path / "out"
        files = {p.name for p in out.iterdir()}
        assert files == {f"run_{a}.tgz", f"run_{b}.tgz", f"keep_{b}.tgz", "logs.tgz",
                         "warpcache.tgz"}  # fmt: skip
        with tarfile.open(out / "logs.tgz") as tar:
            names = set(tar.getnames())
        assert f"./{a}/train_{a}.log" in names and f"./{b}/iterations.txt" in names
        assert f"run {a}: starts at iteration 30" in r.stdout
        assert f"run {b}: starts at iteration 0" in r.stdout
    finally:
        for n in (a, b):
            shutil.rmtree(f"/tmp/run_{n}", ignore_errors=True)


@pytest.mark.parametrize("runs", ["", "x", "x 10 ; x 20", "x ten", "a 1;b 1;c 1;d 1;e 1;f 1"])
def test_many_bad_runs_exit_2_with_one_line(tmp_path, runs):
    r = _run_many(tmp_path, runs, tmp_path / "cache")
    assert r.returncode == 2
    assert r.stderr.startswith("gpu_train_many:") and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "calls.log").exists()  # nothing installed or trained
