"""scripts/warm_cuda_cache.py: CUDA kernels compiled without a GPU, packed as Warp's cache."""

from __future__ import annotations

import tarfile

import pytest
from conftest import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("warm_cuda_cache")


def test_a_kernel_module_compiles_for_sm90_as_ptx_and_cubin(script, tmp_path):
    import magwarp.kernels.commands  # noqa: F401  (registers its kernels)
    import warp as wp
    from warp._src.context import get_module

    script.compile_for_cuda([get_module("magwarp.kernels.commands")], (90,), tmp_path)
    ptx = list(tmp_path.rglob("*.sm90.ptx"))
    cubin = list(tmp_path.rglob("*.sm90.cubin"))
    assert len(ptx) == 1 and len(cubin) == 1
    assert ".target sm_90" in ptx[0].read_text()
    assert cubin[0].read_bytes()[:4] == b"\x7fELF"
    assert wp.get_device().is_cpu  # the CPU machine did it


def test_pack_keeps_the_cache_layout_and_only_the_cuda_artifacts(script, tmp_path):
    cache = tmp_path / "cache"
    gpu = cache / "1.19.0" / "wp_a_123"
    cpu = cache / "1.19.0" / "wp_b_456"
    for d in (gpu, cpu):
        d.mkdir(parents=True)
        (d / f"{d.name}.meta").write_text("{}")
        (d / f"{d.name}.cpp").write_text("//")
        (d / f"{d.name}.o").write_bytes(b"o")
    (gpu / "wp_a_123.sm90.ptx").write_text("ptx")
    (gpu / "wp_a_123.sm90.cubin").write_bytes(b"cubin")
    out = tmp_path / "warpcache.tgz"
    assert script.pack_cuda_artifacts(cache, out) == 2
    with tarfile.open(out) as tar:
        names = sorted(tar.getnames())
    assert names == [f"./1.19.0/wp_a_123/wp_a_123.{x}" for x in ("meta", "sm90.cubin", "sm90.ptx")]
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--policy", "missing.pt", "--out", "w.tgz"], "no such checkpoint"),
        (["--policy", "a.pt", "--out", "w.tgz", "--arch", "9"], "--arch"),
        (["--policy", "a.pt", "--out", "w.tgz", "--worlds", "0"], "--worlds"),
        (["--policy", "a.pt", "--out", "no/such/dir/w.tgz"], "does not exist"),
        (["--out", "w.tgz"], "--policy"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(script, argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert script.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.startswith("warm_cuda_cache: error")
