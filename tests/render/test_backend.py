"""The backend: variant choice, and an LLVM that would abort is refused, not loaded."""

import glob
import os
import subprocess
import sys

import pytest

import lumo
from lumo.render import backend


def libllvm(major):
    found = sorted(glob.glob(f"/usr/lib/*/libLLVM-{major}.so*")
                   + glob.glob(f"/usr/lib/*/libLLVM.so.{major}*"))
    return found[0] if found else None


@pytest.mark.parametrize("major,message", [
    (15, "aborts the process on Dr.Jit 1.5's first kernel"),
    (16, "aborts the process on Dr.Jit 1.5's first kernel"),
    (14, "Dr.Jit found no usable LLVM"),
])
def test_a_broken_llvm_stops_with_a_message(tmp_path, phong_scene_path, major, message):
    path = libllvm(major)
    if path is None:
        pytest.skip(f"no libLLVM {major} on this machine to try")
    env = {**os.environ, "DRJIT_LIBLLVM_PATH": path}
    proc = subprocess.run(
        [sys.executable, "-m", "lumo.cli", "render", str(phong_scene_path), "-o", "x.exr"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    # Exit code 2 with lumo's message, not SIGABRT (-6) inside LLVM.
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "apt-get install -y libllvm19" in proc.stderr
    assert not (tmp_path / "x.exr").exists()


def test_the_loaded_llvm_is_checked():
    major = backend.check_llvm()[0]
    assert major >= 17


def test_variant_resolution(monkeypatch):
    monkeypatch.delenv("LUMO_VARIANT", raising=False)
    assert backend.resolve_variant() == "llvm_ad_rgb"
    monkeypatch.setenv("LUMO_VARIANT", "cuda_ad_rgb")
    assert backend.resolve_variant() == "cuda_ad_rgb"
    assert backend.resolve_variant("llvm_ad_rgb") == "llvm_ad_rgb"  # the argument wins
    with pytest.raises(lumo.BackendError, match="unknown variant 'scalar_rgb'"):
        backend.resolve_variant("scalar_rgb")


def test_cuda_without_a_gpu_is_refused():
    import drjit as dr

    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has a CUDA GPU")
    with pytest.raises(lumo.BackendError, match="needs a CUDA GPU"):
        backend.set_variant("cuda_ad_rgb")


def test_plugins_follow_a_variant_set_by_hand():
    code = (
        "import mitsuba as mi, lumo\n"
        "mi.set_variant('llvm_ad_mono')\n"
        "b = mi.load_dict({'type': 'lumo_phong'})\n"
        "print(mi.variant(), type(b).__name__)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["llvm_ad_mono", "PhongBSDF"]
