"""Compile the CUDA kernels of a training run ahead of time, on a machine without a GPU.

    python scripts/warm_cuda_cache.py --policy CKPT.pt|pretrained --out warpcache.tgz
        [--arch 90] [--worlds 16] [--set KEY=VALUE ...] [--json PATH]

A fresh GPU host spends minutes in NVRTC on a run's first step. This runs, on the CPU, one
training iteration resumed from ``--policy`` (with the ``--set`` overrides the GPU run will
use) and a short evaluation, so that every Warp module they launch is loaded: magwarp's,
Newton's and MuJoCo Warp's, with the overloads of generic kernels and the solver's kernels
built for this model. Each loaded module is then compiled for every ``--arch`` (90: H100
and H200) as PTX and as CUBIN, since Warp chooses between them on the GPU by its driver's
version. ``--out`` is a tarball of the CUDA artifacts in the layout of Warp's kernel cache,
what ``scripts/gpu_train.sh`` unpacks from ``$CACHE/warpcache.tgz``. A module whose hash
differs on the GPU (a kernel chosen by device type) is compiled there as before.
Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import os
import sys
import tarfile
import tempfile
import time
from pathlib import Path


def load_modules(src: Path, worlds: int, overrides: tuple[str, ...], work: Path) -> None:
    """Run one training iteration and a 0.2 s evaluation on the CPU (loads the modules)."""
    from magwarp.evaluation.runner import EvalOptions, evaluate
    from magwarp.rl import load_checkpoint
    from magwarp.train import TrainOptions, train

    start = int(load_checkpoint(src)["iteration"])
    # the GPU's backend: on the CPU, "auto" would step MuJoCo C and load no solver kernel
    overrides = (*overrides, "env.sim.backend=mujoco_warp")
    opts = TrainOptions(resume=src, device="cpu", worlds=worlds, iterations=start + 1,
                        checkpoint_every=0, overrides=overrides, out=work / "run")  # fmt: skip
    train(opts, note=lambda msg: None)
    evaluate(EvalOptions(episodes=2, worlds=2, horizon_s=0.2, p_attach=(0.85,), device="cpu",
                         policy=str(src), overrides=("sim.backend=mujoco_warp",)),
             note=lambda msg: None)  # fmt: skip


def compile_for_cuda(modules, archs: tuple[int, ...], module_dir: Path | None = None) -> None:
    """Compile each Warp module for ``archs`` as PTX and as CUBIN (NVRTC, no GPU needed)
    into Warp's kernel cache (or ``module_dir``)."""
    import warp as wp

    for module in modules:
        for use_ptx in (True, False):
            wp.compile_aot_module(module, arch=list(archs), module_dir=module_dir,
                                  use_ptx=use_ptx)  # fmt: skip


def loaded_modules() -> list:
    """The Warp modules loaded so far (on the CPU)."""
    from warp._src.context import user_modules

    return [m for m in user_modules.values() if m.execs]


def pack_cuda_artifacts(cache: Path, out: Path) -> int:
    """Tar the cache's PTX/CUBIN files (and their modules' .meta) into ``out`` atomically."""
    files = [p for p in cache.rglob("*") if p.suffix in (".ptx", ".cubin")]
    metas = {m for p in files for m in p.parent.glob("*.meta")}
    tmp = out.with_name(f".{out.name}.tmp")
    with tarfile.open(tmp, "w:gz") as tar:
        for p in sorted(set(files) | metas):
            tar.add(p, arcname=f"./{p.relative_to(cache)}")
    os.replace(tmp, out)
    return len(files)


def warm(src: Path, out: Path, archs: tuple[int, ...], worlds: int,
         overrides: tuple[str, ...]) -> dict:  # fmt: skip
    from magwarp.export import resolve_policy

    src = resolve_policy(str(src))
    if not src.is_file():
        raise ValueError(f"--policy {src}: no such checkpoint")
    with tempfile.TemporaryDirectory(prefix="magwarp-aot-") as tmp:
        root = Path(tmp) / "cache"
        os.environ["WARP_CACHE_PATH"] = str(root)  # Warp adds its version, as on the GPU
        import warp as wp

        wp.config.quiet = True
        wp.init()
        if wp.is_cuda_available():
            raise ValueError("a GPU is present: let its run compile for it")
        if not Path(wp.config.kernel_cache_dir).is_relative_to(root):
            raise ValueError("Warp was initialised before this call: run it as a program")
        t0 = time.perf_counter()
        load_modules(src, worlds, overrides, Path(tmp))
        t1 = time.perf_counter()
        modules = loaded_modules()
        compile_for_cuda(modules, archs)
        t2 = time.perf_counter()
        artifacts = pack_cuda_artifacts(root, out)
    return {"policy": str(src), "arch": list(archs), "worlds": worlds,
            "overrides": list(overrides), "modules": len(modules), "artifacts": artifacts,
            "load_s": t1 - t0, "compile_s": t2 - t1, "bytes": out.stat().st_size}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from magwarp import scripting

    ap = scripting.OneLineParser(prog="warm_cuda_cache", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a magwarp train checkpoint, or pretrained")
    ap.add_argument("--out", required=True, help="the tarball to write (.tgz)")
    ap.add_argument("--arch", type=int, action="append", default=None,
                    help="CUDA compute capability x10, repeatable (default 90)")  # fmt: skip
    ap.add_argument("--worlds", type=int, default=16)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="an override, as magwarp train --set")  # fmt: skip
    ap.add_argument("--json", default=None, help="also write the report here")
    a = scripting.parse_or_exit_code(ap, argv)
    if isinstance(a, int):
        return a
    archs = tuple(a.arch or (90,))

    def work() -> dict:
        if a.worlds < 1 or any(x < 50 for x in archs):
            raise ValueError("--worlds >= 1 and --arch a compute capability x10 (e.g. 90)")
        if not Path(a.out).parent.is_dir():
            raise ValueError(f"--out {a.out}: its folder does not exist")
        return warm(Path(a.policy), Path(a.out), archs, a.worlds, tuple(a.overrides))

    return scripting.report_or_exit_code(ap.prog, work, a.json, lambda r: (
        f"wrote {a.out}: {r['modules']} modules, {r['artifacts']} artifacts for "
        f"sm{'/'.join(map(str, archs))}, {r['bytes'] / 2**20:.1f} MiB "
        f"(load {r['load_s']:.0f} s, compile {r['compile_s']:.0f} s)"))  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
