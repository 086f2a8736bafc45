"""Generated C for the NMPC: compile CasADi functions and the Gauss-Newton kernel, cached on disk.

The cache folder is ``$FORMATION_ENV_CACHE/nmpc`` or ``~/.cache/formation_env/nmpc``. Libraries are named by the
SHA-256 of their source, compiler and flags, so a changed problem gives a new build.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

_FUNCTION_CACHE: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """Folder for compiled solver code: ``$FORMATION_ENV_CACHE`` or ``~/.cache/formation_env/nmpc``."""
    root = os.environ.get("FORMATION_ENV_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "formation_env"
    return path / "nmpc"


def find_compiler() -> str | None:
    """The C compiler used for generated code (``$CC``, else gcc / cc / clang on PATH), or None."""
    candidates = [os.environ.get("CC"), "gcc", "cc", "clang"]
    for cc in candidates:
        if cc and shutil.which(cc):
            return cc
    return None


# Generated code: -O1 compiles 40 % faster than -O3 (leader-5: 8 s instead of 13 s) and ran as fast (its hot
# loop, J^T J, is in the kernel, which gets -O3).
CFLAGS = ("-O1", "-fPIC", "-shared")
KERNEL_CFLAGS = ("-O3", "-fPIC", "-shared")


def compile_function(fun: ca.Function, build_info: dict | None = None) -> ca.Function:
    """Return ``fun`` as compiled C, loaded with ``casadi.external``; cached on disk and in memory.

    The cache key is the SHA-256 of the generated C source, the compiler flags and the CasADi version, so any
    change of the problem (parameters, weights, horizon, options baked into the code) gives a new build.
    Raises ``RuntimeError`` when no compiler is available or the build fails.
    """
    cc = find_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set $CC or install gcc)")
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{fun.name()}.c"
        gen = ca.CodeGenerator(cname)
        gen.add(fun)
        gen.generate(tmp + os.sep)
        source = Path(tmp, cname).read_text()
        key = hashlib.sha256((source + cc + " ".join(CFLAGS) + ca.__version__).encode()).hexdigest()[:20]
        if key in _FUNCTION_CACHE:
            if build_info is not None:
                build_info.update(cached="memory", build_time=0.0)
            return _FUNCTION_CACHE[key]
        folder = _writable_cache()
        lib = folder / f"{fun.name()}_{key}.so"
        t0 = time.perf_counter()
        cached = "disk"
        if not lib.exists():
            cached = "no"
            tmp_lib = Path(tmp, lib.name)
            proc = subprocess.run([cc, *CFLAGS, "-o", str(tmp_lib), str(Path(tmp, cname)), "-lm"],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {cname} failed: {proc.stderr[-2000:]}")
            # atomic move so that concurrent builders never load a half-written library
            staged = folder / f".{lib.name}.{os.getpid()}"
            shutil.copyfile(tmp_lib, staged)
            os.replace(staged, lib)
    ext = ca.external(fun.name(), str(lib))
    if build_info is not None:
        build_info.update(cached=cached, build_time=time.perf_counter() - t0, library=str(lib))
    _FUNCTION_CACHE[key] = ext
    return ext


GN_KERNEL_SOURCE = r"""
/* H = J^T J + C^T C (n x n, column-major), g = J^T r, for J (nr x n) and C (nc x n) column-major whose column j
   is zero above row rs[j] (cs[j] for C): every entry is a contiguous dot product. */
static double dot_from(const double* a, const double* b, int start, int end) {
  double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
  int k = start;
  for (; k + 3 < end; k += 4) {
    s0 += a[k] * b[k]; s1 += a[k + 1] * b[k + 1]; s2 += a[k + 2] * b[k + 2]; s3 += a[k + 3] * b[k + 3];
  }
  for (; k < end; ++k) s0 += a[k] * b[k];
  return (s0 + s1) + (s2 + s3);
}
void gn_hessian(int nr, int nc, int n, const double* J, const double* r, const int* rs,
                const double* C, const int* cs, double* H, double* g) {
  for (int j = 0; j < n; ++j) {
    const double* Jj = J + (long)j * nr;
    const double* Cj = C + (long)j * nc;
    g[j] = dot_from(Jj, r, rs[j], nr);
    for (int i = j; i < n; ++i) {
      const double* Ji = J + (long)i * nr;
      const double* Ci = C + (long)i * nc;
      int a = rs[i] > rs[j] ? rs[i] : rs[j];
      int b = cs[i] > cs[j] ? cs[i] : cs[j];
      double h = dot_from(Ji, Jj, a, nr) + dot_from(Ci, Cj, b, nc);
      H[i + (long)j * n] = h;
      H[j + (long)i * n] = h;
    }
  }
}
"""

_KERNEL = None


def gn_kernel(build_info: dict | None = None):
    """The compiled ``gn_hessian`` C kernel (ctypes), cached on disk like the generated code; None on failure."""
    global _KERNEL
    if _KERNEL is not None:
        return _KERNEL
    cc = find_compiler()
    if cc is None:
        return None
    key = hashlib.sha256((GN_KERNEL_SOURCE + cc + " ".join(KERNEL_CFLAGS)).encode()).hexdigest()[:20]
    folder = _writable_cache()
    lib = folder / f"gn_kernel_{key}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp, "gn_kernel.c")
            src.write_text(GN_KERNEL_SOURCE)
            out = Path(tmp, lib.name)
            proc = subprocess.run([cc, *KERNEL_CFLAGS, "-o", str(out), str(src)], capture_output=True, text=True)
            if proc.returncode != 0:
                warnings.warn(f"compiling the Gauss-Newton kernel failed, using numpy: {proc.stderr[-500:]}",
                              stacklevel=3)
                return None
            staged = folder / f".{lib.name}.{os.getpid()}"
            shutil.copyfile(out, staged)
            os.replace(staged, lib)
    dll = ctypes.CDLL(str(lib))
    fun = dll.gn_hessian
    fun.restype = None
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    fun.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, dp, dp, ip, dp, ip, dp, dp]
    _KERNEL = fun
    return fun


def _writable_cache() -> Path:
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError:  # read-only home: cache for this process only
        folder = Path(tempfile.mkdtemp(prefix="formation_env_nmpc_"))
    return folder


