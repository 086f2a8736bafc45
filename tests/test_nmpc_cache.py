"""Generated-code cache of the NMPC (issue 7, sections 5 and 7): broken or read-only caches never crash, never stay
slow silently, and leave nothing behind.

Every test works in a temporary cache folder (``$FORMATION_ENV_CACHE``) with the in-memory caches reset. A library
is corrupted only in a folder this process has not loaded it from (the loader would otherwise reuse the mapping it
already has), and truncation is tried in a child process, since the code before the fix died of SIGBUS there.
"""

import ctypes
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

import casadi as ca  # noqa: E402

from baselines.nmpc import codegen  # noqa: E402

pytestmark = pytest.mark.skipif(codegen.find_compiler() is None, reason="needs a C compiler")

REPO = Path(__file__).resolve().parents[1]
X = [0.5, -1.0, 2.0]


def _tiny(name="tiny"):
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.sumsqr(x) + ca.sin(x[0])])


def _expected(name="tiny"):
    return float(_tiny(name)(X))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache folder (returned: the ``nmpc`` folder inside it) and empty in-memory caches."""
    _use_cache(monkeypatch, tmp_path / "cache")
    return tmp_path / "cache" / "nmpc"


def _use_cache(monkeypatch, root: Path):
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(root))
    monkeypatch.setattr(codegen, "_FUNCTION_CACHE", {})
    monkeypatch.setattr(codegen, "_KERNEL", None)


def _seed_library(tmp_path, monkeypatch, cache: Path, kernel=False) -> Path:
    """Build a library in a separate seed folder and return the path it has in ``cache`` (not created there)."""
    _use_cache(monkeypatch, tmp_path / "seed")
    if kernel:
        assert codegen.gn_kernel() is not None
    else:
        codegen.compile_function(_tiny())
    (seeded,) = (tmp_path / "seed" / "nmpc").glob("gn_kernel_*.so" if kernel else "tiny_*.so")
    _use_cache(monkeypatch, cache.parent)
    cache.mkdir(parents=True, exist_ok=True)
    return cache / seeded.name


def _kernel_is_right(kernel) -> bool:
    """H = J^T J + C^T C and g = J^T r from the C kernel against numpy on a small dense problem."""
    rng = np.random.default_rng(0)
    nr, nc, n = 7, 3, 4
    J, C = np.asfortranarray(rng.normal(size=(nr, n))), np.asfortranarray(rng.normal(size=(nc, n)))
    r = rng.normal(size=nr)
    zeros = np.zeros(n, dtype=np.int32)
    H, g = np.zeros((n, n), order="F"), np.zeros(n)
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    kernel(nr, nc, n, J.ctypes.data_as(dp), r.ctypes.data_as(dp), zeros.ctypes.data_as(ip), C.ctypes.data_as(dp),
           zeros.ctypes.data_as(ip), H.ctypes.data_as(dp), g.ctypes.data_as(dp))
    return np.allclose(H, J.T @ J + C.T @ C) and np.allclose(g, J.T @ r)


# ------------------------------------------------------------------------------------------- child processes
_CHILD = textwrap.dedent("""
    import json, os, sys, warnings
    import casadi as ca
    from baselines.nmpc import codegen
    warnings.simplefilter("always")
    probe = codegen.cache_dir() / f"probe-{os.getpid()}"
    try:
        probe.touch()
        probe.unlink()
        out = {"cache_writable": True}
    except OSError:
        out = {"cache_writable": False}
    with warnings.catch_warnings(record=True) as caught:
        for name in sys.argv[1].split(","):
            x = ca.SX.sym("x", 3)
            info = {}
            fun = codegen.compile_function(ca.Function(name, [x], [ca.sumsqr(x) + ca.sin(x[0])]), info)
            out[name] = dict(info, value=float(fun([0.5, -1.0, 2.0])))
        kernel_info = {}
        out["kernel"] = dict(kernel_info, loaded=codegen.gn_kernel(kernel_info) is not None)
    out["warnings"] = [str(w.message) for w in caught]
    print("RESULT" + json.dumps(out))
""")


def _child(cache_root: Path, names="tiny", env=None, drop_root_write=False) -> tuple[subprocess.CompletedProcess, dict]:
    """Run compile_function on ``names`` and gn_kernel in a fresh Python; returns the process and its report."""
    code = _CHILD
    if drop_root_write:  # root ignores file modes: give up the capabilities that let it, then start afresh
        code = textwrap.dedent("""
            import ctypes, os, sys
            libc = ctypes.CDLL(None, use_errno=True)
            for cap in (1, 2):  # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, from the bounding set (effective at exec)
                if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
                    sys.exit(77)
            os.execv(sys.executable, [sys.executable, "-c", sys.argv[2], sys.argv[1]])
        """)
    full_env = {**os.environ, "FORMATION_ENV_CACHE": str(cache_root), "PYTHONPATH": str(REPO), **(env or {})}
    proc = subprocess.run([sys.executable, "-c", code, names, _CHILD], env=full_env, capture_output=True, text=True,
                          timeout=300)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT")]
    return proc, (json.loads(lines[-1][len("RESULT"):]) if lines else {})


# ----------------------------------------------------------------------------------------------------- tests
def test_truncated_library_is_rebuilt_not_a_crash(tmp_path):
    root = tmp_path / "cache"
    proc, first = _child(root)
    assert proc.returncode == 0, proc.stderr
    libs = sorted((root / "nmpc").glob("*.so"))
    assert [lib.name.split("_")[0] for lib in libs] == ["gn", "tiny"]
    good = {lib: lib.read_bytes() for lib in libs}
    for lib, data in good.items():
        lib.write_bytes(data[: len(data) // 3])  # what a full disk or a killed copy leaves
    proc, again = _child(root)
    assert proc.returncode == 0, f"exit code {proc.returncode} (SIGBUS is -7): {proc.stderr[-2000:]}"
    assert again["tiny"]["cached"] == "no" and again["tiny"]["value"] == pytest.approx(_expected())
    assert again["kernel"]["loaded"] and again["kernel"].get("kernel_cached") == "no"
    for lib in libs:
        assert any(str(lib) in w and "broken" in w for w in again["warnings"]), again["warnings"]
        assert lib.stat().st_size == len(good[lib]) and lib.read_bytes()[:4] == b"\x7fELF"
    proc, third = _child(root)  # the rebuilt libraries are accepted as they are
    assert third["tiny"]["cached"] == "disk" and third["kernel"].get("kernel_cached") == "disk"
    assert third["warnings"] == []


@pytest.mark.parametrize("corruption", ["text file", "same size, not ELF", "one byte changed"])
def test_broken_library_is_rebuilt_with_a_warning(tmp_path, monkeypatch, cache, corruption):
    lib = _seed_library(tmp_path, monkeypatch, cache)
    seeded = tmp_path / "seed" / "nmpc" / lib.name
    good = seeded.read_bytes()
    for record in seeded.parent.glob(seeded.name + ".*"):  # whatever the cache keeps next to the library
        (cache / record.name).write_bytes(record.read_bytes())
    if corruption == "text file":
        lib.write_bytes(b"not a shared library\n")
    elif corruption == "same size, not ELF":
        lib.write_bytes(b"\0" * len(good))
    else:  # the last byte lies in the section headers, which the loader does not read: it would load silently
        lib.write_bytes(good[:-1] + bytes([good[-1] ^ 0x5A]))
    info = {}
    with pytest.warns(UserWarning, match=f"{lib.name} is broken"):
        fun = codegen.compile_function(_tiny(), info)
    assert info["cached"] == "no" and info["library"] == str(lib)
    assert float(fun(X)) == pytest.approx(_expected())
    assert lib.read_bytes()[:4] == b"\x7fELF"
    monkeypatch.setattr(codegen, "_FUNCTION_CACHE", {})
    info = {}
    codegen.compile_function(_tiny(), info)  # no warning (pytest's filterwarnings would not show one: check it)
    assert info["cached"] == "disk"


def test_corrupt_kernel_is_rebuilt(tmp_path, monkeypatch, cache):
    lib = _seed_library(tmp_path, monkeypatch, cache, kernel=True)
    lib.write_bytes(b"\x7fELF but nothing else")
    info = {}
    with pytest.warns(UserWarning, match=f"{lib.name} is broken"):
        kernel = codegen.gn_kernel(info)
    assert kernel is not None and info.get("kernel_cached") == "no" and _kernel_is_right(kernel)


def test_unloadable_kernel_falls_back_to_numpy(tmp_path, monkeypatch, cache):
    fake_cc = tmp_path / "fake-cc"  # "succeeds" but writes something that is no library
    fake_cc.write_text('#!/bin/sh\nwhile [ "$1" != "-o" ]; do shift; done\necho junk > "$2"\n')
    fake_cc.chmod(0o755)
    monkeypatch.setenv("CC", str(fake_cc))
    with pytest.warns(UserWarning, match="using numpy"):
        assert codegen.gn_kernel() is None
    with pytest.raises(RuntimeError, match="not a shared library"):
        codegen.compile_function(_tiny())
    assert not any(cache.glob("*.so")), "a broken build was put in the cache"


def test_read_only_cache_is_used_and_left_clean(tmp_path, monkeypatch, cache):
    info = {}
    codegen.compile_function(_tiny(), info)
    assert codegen.gn_kernel() is not None
    (kernel_lib,) = cache.glob("gn_kernel_*.so")
    before = sorted(p.name for p in cache.iterdir())
    private_tmp = tmp_path / "tmp"
    private_tmp.mkdir()
    cache.chmod(0o555)
    try:
        proc, report = _child(cache.parent, names="tiny,missing", env={"TMPDIR": str(private_tmp)},
                              drop_root_write=os.geteuid() == 0)
        after = sorted(p.name for p in cache.iterdir())
    finally:
        cache.chmod(0o755)
    if proc.returncode == 77:
        pytest.skip("root cannot give up its write override here, so no folder is read-only")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert report["cache_writable"] is False, "the cache folder is writable: the test would prove nothing"
    assert report["tiny"]["cached"] == "disk" and report["tiny"]["library"] == info["library"]
    assert report["kernel"].get("kernel_cached") == "disk"
    assert report["kernel"].get("kernel_library") == str(kernel_lib)
    assert report["missing"]["cached"] == "no" and report["missing"]["value"] == pytest.approx(_expected("missing"))
    assert any("not writable" in w and "missing_" in w for w in report["warnings"]), report["warnings"]
    assert after == before, "the read-only cache folder was written to"
    assert list(private_tmp.iterdir()) == [], "temporary folders were left behind"


def test_interrupted_write_leaves_no_temporary_file(monkeypatch, cache):
    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(codegen.os, "replace", full_disk)
    info = {}
    with pytest.warns(UserWarning, match="No space left"):
        fun = codegen.compile_function(_tiny(), info)
    assert float(fun(X)) == pytest.approx(_expected()) and info["cached"] == "no"
    assert sorted(p.name for p in cache.iterdir()) == [], "a temporary or incomplete file was left in the cache"


def test_stale_temporaries_of_killed_builds_are_removed(cache):
    cache.mkdir(parents=True)
    stale, fresh = cache / ".tiny_0123.so.4242", cache / ".tiny_0123.so.4243.ab12cd34.tmp"
    stale.write_bytes(b"half a library")
    fresh.write_bytes(b"another process is writing this one right now")
    os.utime(stale, (1.0e9, 1.0e9))  # 2001: long dead
    codegen.compile_function(_tiny())
    assert not stale.exists() and fresh.exists()
