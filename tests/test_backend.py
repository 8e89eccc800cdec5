import os
import subprocess
import sys

import pytest

from diffav.errors import BackendError
from diffav.render import backend as bk


def test_import_sets_no_variant():
    code = "import diffav, diffav.render, diffav.body, diffav.uv, sys; print('mitsuba' in sys.modules, 'anny' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_set_backend_picks_llvm_here(backend):
    import mitsuba as mi

    assert backend.variant == mi.variant()
    # This machine has no GPU: CUDA is skipped and the CPU variant is chosen.
    assert backend.variant in ("cuda_ad_rgb", "llvm_ad_rgb")
    if backend.device == "llvm":
        assert bk.llvm_version(backend.llvm_path) >= bk.MIN_LLVM


@pytest.mark.parametrize(
    "name,ver",
    [("libLLVM-19.so", 19), ("libLLVM.so.19.1", 19), ("libLLVM-15.so.1", 15), ("libLLVM-14.0.6.so.1", 14), ("libLLVM.dylib", None)],
)
def test_llvm_version_from_name(name, ver):
    assert bk.llvm_version(name) == ver


def test_find_libllvm_ignores_old_versions(tmp_path, monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    (tmp_path / "libLLVM-15.so").write_bytes(b"")
    assert bk.find_libllvm(search_globs=(str(tmp_path / "libLLVM*.so*"),)) is None
    (tmp_path / "libLLVM-18.so").write_bytes(b"")
    (tmp_path / "libLLVM.so.19.1").write_bytes(b"")
    assert bk.find_libllvm(search_globs=(str(tmp_path / "libLLVM*.so*"),)).endswith("libLLVM.so.19.1")


def test_override_must_exist(monkeypatch, tmp_path):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "nope.so"))
    with pytest.raises(BackendError, match="DRJIT_LIBLLVM_PATH"):
        bk.find_libllvm()


def test_no_llvm_is_one_line_error_not_abort(tmp_path):
    # In a fresh process with no LLVM >= 16 visible and only the CPU variant asked for, the
    # error names what to install instead of letting Dr.Jit abort on LLVM 15.
    code = (
        "import diffav.render.backend as b\n"
        "b.LLVM_SEARCH_GLOBS=()\n"
        "b.find_libllvm.__defaults__=(16, ())\n"
        "from diffav.errors import BackendError\n"
        "try:\n    b.set_backend('llvm_ad_rgb')\nexcept BackendError as e:\n    print('ERR', e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    line = res.stdout.strip()
    assert line.startswith("ERR") and "libllvm19" in line and "\n" not in line


def test_ensure_backend_differentiable(backend):
    assert bk.ensure_backend(differentiable=True).differentiable
