"""Generated C for the NMPC: compile CasADi functions and the Gauss-Newton kernel, cached on disk.

The cache folder is ``$FORMATION_ENV_CACHE/nmpc`` or ``~/.cache/formation_env/nmpc``. Libraries are named by the
SHA-256 of their source, compiler and flags, so a changed problem gives a new build.

Each library ``name.so`` comes with a record ``name.so.sha256`` (its SHA-256 and size in bytes). A cached library is
loaded only when its header is that of a shared library and its size and SHA-256 match the record; otherwise it is
rebuilt, with a warning naming the file (a truncated library would crash the process with SIGBUS when loaded, and
any other broken one would silently leave the solver in CasADi's virtual machine). Both files are written to a
temporary file in the cache folder first and then renamed over the final name, the record after the library, so a
reader never sees a half-written file. A cache folder that is not writable is still read; what it lacks is built in a
temporary folder of this process, loaded, and removed again.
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
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import casadi as ca

from baselines.files import write_atomic

_FUNCTION_CACHE: dict[str, ca.Function] = {}

_Loaded = TypeVar("_Loaded")
# first bytes of a shared library: ELF (Linux), Mach-O 32/64 bit in either byte order and universal (macOS)
_LIBRARY_MAGIC = (b"\x7fELF", b"\xfe\xed\xfa\xce", b"\xce\xfa\xed\xfe", b"\xfe\xed\xfa\xcf", b"\xcf\xfa\xed\xfe",
                  b"\xca\xfe\xba\xbe")
_RECORD_SUFFIX = ".sha256"
_STALE_AFTER = 3600.0  # s: temporary files in the cache folder older than this were left by a killed build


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


# Generated code: -O3. With the input coordinates of eq. 4 (rti.py) the QP data is the largest part of a solve, and -O3
# evaluates it 15 % faster than -O1 for the paper-5 leader (0.47 against 0.55 ms CPU, min of 5 x 300 calls, same
# run) for a longer first build (leader-5: about 30 s instead of 13 s on the shared machine; cached afterwards).
# (-O1 had been chosen when both ran as fast; -O2 was no faster than -O1.)
CFLAGS = ("-O3", "-fPIC", "-shared")
KERNEL_CFLAGS = ("-O3", "-fPIC", "-shared")


def compile_function(fun: ca.Function, build_info: dict | None = None) -> ca.Function:
    """Return ``fun`` as compiled C, loaded with ``casadi.external``; cached on disk and in memory.

    The cache key is the SHA-256 of the generated C source, the compiler flags and the CasADi version, so any
    change of the problem (parameters, weights, horizon, options baked into the code) gives a new build. A cached
    library that fails validation or loading is rebuilt, with a warning. ``build_info`` receives ``cached``
    ("memory", "disk" or "no"), ``build_time`` (s) and ``library`` (its path).
    Raises ``RuntimeError`` when no compiler is available, the build fails or the built library cannot be loaded.
    """
    cc = find_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set $CC or install gcc)")
    with tempfile.TemporaryDirectory(prefix="formation_env_nmpc_") as tmp:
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
        t0 = time.perf_counter()

        def build(out: Path) -> None:
            _run_compiler([cc, *CFLAGS, "-o", str(out), cname, "-lm"], cwd=tmp, what=cname)

        def load(path: Path) -> ca.Function:
            return ca.external(fun.name(), str(path))

        ext, cached, lib = _cached_library(f"{fun.name()}_{key}.so", build, load)
    if build_info is not None:
        build_info.update(cached=cached, build_time=time.perf_counter() - t0, library=str(lib))
    _FUNCTION_CACHE[key] = ext
    return ext


GN_KERNEL_SOURCE = r"""
/* H = J^T J + C^T C (n x n, column-major), g = J^T r, for J (nr x n) and C (nc x n) column-major whose column j
   is zero above row rs[j] (cs[j] for C). H is formed in 4 x 4 tiles (4 columns: one input stage): each tile is
   16 contiguous dot products over the rows below the tile's first nonzero row, run together on 2-wide vectors
   (GCC / Clang vector extensions; 2 loads per 4 multiply-adds instead of 2 per 1). */
typedef double v2 __attribute__((vector_size(16), aligned(8)));
static inline v2 load2(const double* p) { v2 v; __builtin_memcpy(&v, p, sizeof v); return v; }
static double dot_from(const double* a, const double* b, int start, int end) {
  double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
  int k = start;
  for (; k + 3 < end; k += 4) {
    s0 += a[k] * b[k]; s1 += a[k + 1] * b[k + 1]; s2 += a[k + 2] * b[k + 2]; s3 += a[k + 3] * b[k + 3];
  }
  for (; k < end; ++k) s0 += a[k] * b[k];
  return (s0 + s1) + (s2 + s3);
}
/* out[a][b] = sum_{start <= k < end} x[a][k] y[b][k], a, b < 4 */
static void tile44(const double* const x[4], const double* const y[4], int start, int end, double out[4][4]) {
  v2 acc[4][4];
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b) acc[a][b] = (v2){0.0, 0.0};
  int k = start;
  for (; k + 1 < end; k += 2) {
    v2 y0 = load2(y[0] + k), y1 = load2(y[1] + k), y2 = load2(y[2] + k), y3 = load2(y[3] + k);
    for (int a = 0; a < 4; ++a) {
      v2 xa = load2(x[a] + k);
      acc[a][0] += xa * y0; acc[a][1] += xa * y1; acc[a][2] += xa * y2; acc[a][3] += xa * y3;
    }
  }
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b) out[a][b] = acc[a][b][0] + acc[a][b][1] + (k < end ? x[a][k] * y[b][k] : 0.0);
}
/* the columns c0 .. c0 + 3 of M (ld rows; past n the last column is repeated) and their first nonzero row */
static int tile_columns(const double* M, int ld, const int* starts, int c0, int n, const double* cols[4]) {
  int first = ld;
  for (int a = 0; a < 4; ++a) {
    int c = c0 + a < n ? c0 + a : n - 1;
    cols[a] = M + (long)c * ld;
    if (starts[c] < first) first = starts[c];
  }
  return first;
}
void gn_hessian(int nr, int nc, int n, const double* J, const double* r, const int* rs,
                const double* C, const int* cs, double* H, double* g) {
  for (int j = 0; j < n; ++j) g[j] = dot_from(J + (long)j * nr, r, rs[j], nr);
  for (int j0 = 0; j0 < n; j0 += 4) {
    const double *Jj[4], *Cj[4];
    int rj = tile_columns(J, nr, rs, j0, n, Jj), cj = tile_columns(C, nc, cs, j0, n, Cj);
    for (int i0 = j0; i0 < n; i0 += 4) {
      const double *Ji[4], *Ci[4];
      int ri = tile_columns(J, nr, rs, i0, n, Ji), ci = tile_columns(C, nc, cs, i0, n, Ci);
      double hj[4][4], hc[4][4];
      tile44(Ji, Jj, ri > rj ? ri : rj, nr, hj);
      tile44(Ci, Cj, ci > cj ? ci : cj, nc, hc);
      for (int a = 0; a < 4 && i0 + a < n; ++a)
        for (int b = 0; b < 4 && j0 + b < n; ++b) {
          int i = i0 + a, j = j0 + b;
          if (i < j) continue;
          double h = hj[a][b] + hc[a][b];
          H[i + (long)j * n] = h;
          H[j + (long)i * n] = h;
        }
    }
  }
}
/* The condensed QP's matrices arrive packed (``rti._packed``): block b of a table (first row, rows, first
   column, columns) is rows x columns, dense column-major, at those rows and columns of its matrix, the blocks one
   after the other. gn_qp unpacks J, C and the speed rows A (only the blocks are written: the structural zeros of
   the dense matrices stay as they were allocated), forms H and g with gn_hessian, and adds the input-only
   residual rows (their blocks Gh, residuals rh at the blocks' first rows): H += Gh^T Gh, g += Gh^T rh. */
struct gn_qp_args {
  int nr, nc, n, na, nbj, nbc, nba, nbh;
  const int *tj, *tc, *ta, *th, *rs, *cs;
  const double *Jp, *Cp, *Ap, *Hp, *r, *rh;
  double *J, *C, *A, *H, *g;
};
static void unpack_blocks(int nb, const int* table, const double* packed, int ld, double* dense) {
  for (int b = 0; b < nb; ++b) {
    int row0 = table[4 * b], rows = table[4 * b + 1], col0 = table[4 * b + 2], cols = table[4 * b + 3];
    for (int c = 0; c < cols; ++c, packed += rows) {
      double* out = dense + row0 + (long)(col0 + c) * ld;
      for (int k = 0; k < rows; ++k) out[k] = packed[k];
    }
  }
}
static void add_blocks(int nb, const int* table, const double* packed, const double* r, int n, double* H, double* g) {
  for (int b = 0; b < nb; ++b) {
    int row0 = table[4 * b], rows = table[4 * b + 1], col0 = table[4 * b + 2], cols = table[4 * b + 3];
    for (int i = 0; i < cols; ++i) {
      const double* Gi = packed + (long)i * rows;
      g[col0 + i] += dot_from(Gi, r + row0, 0, rows);
      for (int j = 0; j < cols; ++j)
        H[col0 + i + (long)(col0 + j) * n] += dot_from(Gi, packed + (long)j * rows, 0, rows);
    }
    packed += (long)rows * cols;
  }
}
void gn_qp(const struct gn_qp_args* a) {
  unpack_blocks(a->nbj, a->tj, a->Jp, a->nr, a->J);
  unpack_blocks(a->nbc, a->tc, a->Cp, a->nc, a->C);
  unpack_blocks(a->nba, a->ta, a->Ap, a->na, a->A);
  gn_hessian(a->nr, a->nc, a->n, a->J, a->r, a->rs, a->C, a->cs, a->H, a->g);
  add_blocks(a->nbh, a->th, a->Hp, a->rh, a->n, a->H, a->g);
}
"""


class GnQpArgs(ctypes.Structure):
    """The arguments of ``gn_qp`` (``struct gn_qp_args``): sizes, block tables, packed inputs, dense outputs."""

    _fields_ = ([(name, ctypes.c_int) for name in ("nr", "nc", "n", "na", "nbj", "nbc", "nba", "nbh")]
                + [(name, ctypes.POINTER(ctypes.c_int)) for name in ("tj", "tc", "ta", "th", "rs", "cs")]
                + [(name, ctypes.POINTER(ctypes.c_double))
                   for name in ("Jp", "Cp", "Ap", "Hp", "r", "rh", "J", "C", "A", "H", "g")])
_KERNEL = None


def gn_kernel(build_info: dict | None = None):
    """The compiled ``gn_hessian`` C kernel (ctypes), cached on disk like the generated code.

    Returns None, with a warning, when the kernel cannot be built or loaded (the caller then forms the Gauss-Newton
    Hessian with numpy); also None, silently, when there is no C compiler. ``build_info`` receives
    ``kernel_cached`` ("memory", "disk" or "no") and ``kernel_library`` (its path).
    """
    lib = _kernel_library(build_info)
    return None if lib is None else lib.gn_hessian


def gn_qp_kernel(build_info: dict | None = None):
    """``gn_qp`` of the same library as ``gn_kernel``: called with a pointer to a ``GnQpArgs``, it unpacks the
    condensed QP's packed blocks and forms H and g. None exactly when ``gn_kernel`` is None."""
    lib = _kernel_library(build_info)
    return None if lib is None else lib.gn_qp


def _kernel_library(build_info: dict | None):
    global _KERNEL
    if _KERNEL is not None:
        if build_info is not None:
            build_info["kernel_cached"] = "memory"
        return _KERNEL
    cc = find_compiler()
    if cc is None:
        return None
    key = hashlib.sha256((GN_KERNEL_SOURCE + cc + " ".join(KERNEL_CFLAGS)).encode()).hexdigest()[:20]

    def build(out: Path) -> None:
        Path(out.parent, "gn_kernel.c").write_text(GN_KERNEL_SOURCE)
        _run_compiler([cc, *KERNEL_CFLAGS, "-o", out.name, "gn_kernel.c"], cwd=out.parent, what="gn_kernel.c")

    try:
        lib, cached, path = _cached_library(f"gn_kernel_{key}.so", build, _load_kernel)
    except RuntimeError as err:
        warnings.warn(f"the Gauss-Newton kernel is not available, using numpy: {err}", stacklevel=3)
        return None
    if build_info is not None:
        build_info.update(kernel_cached=cached, kernel_library=str(path))
    _KERNEL = lib
    return lib


def _load_kernel(path: Path) -> ctypes.CDLL:
    try:
        lib = ctypes.CDLL(str(path))
        hessian, qp = lib.gn_hessian, lib.gn_qp
    except AttributeError as err:  # a library without the symbols
        raise OSError(f"{path} has no gn_hessian / gn_qp: {err}") from err
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    hessian.restype = None
    hessian.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, dp, dp, ip, dp, ip, dp, dp]
    qp.restype = None
    qp.argtypes = [ctypes.POINTER(GnQpArgs)]
    return lib


# ------------------------------------------------------------------------------------------------------ the cache
def _cached_library(name: str, build: Callable[[Path], None],
                    load: Callable[[Path], _Loaded]) -> tuple[_Loaded, str, Path]:
    """Load library ``name`` from the cache folder, or build it; returns (loaded, "disk" or "no", path loaded).

    ``build(out)`` writes the library to ``out`` (in a private temporary folder) or raises ``RuntimeError``. A cached
    library is loaded only after ``_library_problem`` found nothing wrong; a broken one is rebuilt with a warning.
    The build is installed atomically in the cache folder; when that folder is not writable, it is loaded from the
    private folder, which is removed before returning (the loaded mapping stays valid). Raises ``RuntimeError``.
    """
    lib = cache_dir() / name
    problem = _library_problem(lib)
    if problem is None:
        try:
            return load(lib), "disk", lib
        except (OSError, RuntimeError) as err:
            problem = f"it could not be loaded: {err}"
    if problem != "missing":
        warnings.warn(f"cached library {lib} is broken ({problem}); rebuilding it", stacklevel=3)
    with tempfile.TemporaryDirectory(prefix="formation_env_nmpc_") as tmp:
        built = Path(tmp, name)
        try:
            build(built)
        except OSError as err:
            raise RuntimeError(f"building {name} failed: {err}") from err
        if not _has_library_magic(built):
            raise RuntimeError(f"the compiler wrote {built.name}, which is not a shared library")
        failure = _install(built, lib)
        target = built if failure else lib
        if failure:
            warnings.warn(f"cache folder {lib.parent} is not writable ({failure}): {name} was built for this process "
                          "only", stacklevel=3)
        try:
            return load(target), "no", target
        except (OSError, RuntimeError) as err:
            raise RuntimeError(f"the freshly built {target} could not be loaded: {err}") from err


def _library_problem(lib: Path) -> str | None:
    """What is wrong with cached library ``lib``: None when it is valid, "missing" when absent, else the reason.

    Valid means: a shared-library header and the size and SHA-256 stored in its record ``lib.sha256``.
    """
    try:
        with open(lib, "rb") as file:
            size = os.fstat(file.fileno()).st_size
            record = _read_record(lib)
            if record is None:
                return f"no readable record {lib.name}{_RECORD_SUFFIX} (an older version or an interrupted build)"
            if size != record[1]:
                return f"{size} bytes where {record[1]} were written"
            if file.read(4) not in _LIBRARY_MAGIC:
                return "not a shared library"
            file.seek(0)
            if hashlib.file_digest(file, "sha256").hexdigest() != record[0]:
                return "its SHA-256 differs from the one recorded when it was written"
    except FileNotFoundError:
        return "missing"
    except OSError as err:
        return f"it cannot be read: {err}"
    return None


def _read_record(lib: Path) -> tuple[str, int] | None:
    try:
        digest, size = Path(str(lib) + _RECORD_SUFFIX).read_text().split()
        return digest, int(size)
    except (OSError, ValueError):
        return None


def _has_library_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as file:
            return file.read(4) in _LIBRARY_MAGIC
    except OSError:  # the compiler reported success but wrote nothing
        return False


def _run_compiler(command: list[str], cwd: str | Path, what: str) -> None:
    """Run the compiler in ``cwd`` (relative source names keep the output independent of the temporary folder)."""
    try:
        proc = subprocess.run(command, cwd=cwd, capture_output=True, text=True)
    except OSError as err:
        raise RuntimeError(f"compiling {what} failed: {err}") from err
    if proc.returncode != 0:
        raise RuntimeError(f"compiling {what} failed: {proc.stderr[-2000:]}")


def _install(built: Path, lib: Path) -> str | None:
    """Copy ``built`` to ``lib``, then write its record, each atomically; None on success, else why it failed."""
    folder = lib.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return str(err)
    _remove_stale_temporaries(folder)
    data = built.read_bytes()
    record = f"{hashlib.sha256(data).hexdigest()} {len(data)}\n".encode()
    try:
        write_atomic(lib, data)
        write_atomic(Path(str(lib) + _RECORD_SUFFIX), record)
    except OSError as err:
        return str(err)
    return None


def _remove_stale_temporaries(folder: Path) -> None:
    """Remove temporary files (names starting with a dot) that killed builds left in the cache folder."""
    now = time.time()
    for path in folder.glob(".*"):
        try:
            if path.is_file() and now - path.stat().st_mtime > _STALE_AFTER:
                path.unlink()
        except OSError:
            pass
