"""Running the fast solver's iteration over a batch: compiled C, or CasADi's virtual machine.

:class:`Kernel` iterates ``step`` from ``init`` until each problem is done (or ``max_iter``) and
then calls ``finish``. With a C compiler on the machine (``cc``, or ``$CC``), the CasADi functions
are generated as C, a small driver loops over the batch (in parallel with OpenMP where the
compiler has it, for batches of at least ``PARALLEL_BATCH`` problems), and the shared library is
cached under ``$COOP_AUV_CACHE`` (default ``~/.cache/coop_auv``) by the hash of its source.
Without a compiler the same functions run on CasADi's virtual machine, mapped over the batch:
slower, same results.

Loading a shared library runs its code, so the cache is trusted only as far as it is private:
the directory is created ``0700``, and one that is another user's or writable by group or others
is not used (the kernel is built in a private temporary directory instead). Next to each library
``kernel_<hash>.sha256`` records the sha256 of its bytes at build; a cached library is loaded only
if it is the user's, not writable by group or others, and has the recorded hash, else it is
rebuilt (with a warning, unless it merely had no record). A library that does not load is rebuilt
once; if compiling or loading still fails, the kernel warns and runs on the virtual machine, so
a solve never raises for it.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import stat
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from estimators.interior_point import IterationFunctions

#: Problems per call from which the driver runs OpenMP threads. Below it one thread is faster:
#: a solve takes microseconds, and waiting threads cost much more when the cores are shared
#: (with the learner's own threads, or other processes).
PARALLEL_BATCH = 1024

_DRIVER = r"""
#include <math.h>
#include <string.h>
#define NV {nv}
#define NZ {nz}
#define NP {np}
#define PARALLEL_BATCH {parallel_batch}

static int run_one(const casadi_real* z0, const casadi_real* p, casadi_real* out, long long max_iter) {{
  casadi_real v[NV], v_next[NV], done = 0.0;
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_int iw[{sz_iw}];
  casadi_real w[{sz_w}];
  long long it = 0;
  arg[0] = z0; arg[1] = p; res[0] = v;
  if (coop_auv_init(arg, res, iw, w, 0)) return 1;
  for (; it < max_iter; ++it) {{
    arg[0] = v; arg[1] = p; res[0] = v_next; res[1] = &done;
    if (coop_auv_step(arg, res, iw, w, 0)) return 1;
    memcpy(v, v_next, sizeof(v));
    if (done > 0.5) break;
  }}
  arg[0] = v; arg[1] = p; res[0] = out; res[1] = out + NZ; res[2] = out + NZ + 1;
  if (coop_auv_finish(arg, res, iw, w, 0)) return 1;
  out[NZ + 2] = (casadi_real)(done > 0.5 ? it : max_iter);
  return 0;
}}

int coop_auv_run(long long batch, long long max_iter, const casadi_real* z0, const casadi_real* p,
                 casadi_real* out) {{
  int failures = 0;
  #pragma omp parallel for schedule(static) reduction(+:failures) if(batch >= PARALLEL_BATCH)
  for (long long b = 0; b < batch; ++b) {{
    casadi_real* row = out + b * (NZ + 3);
    if (run_one(z0 + b * NZ, p + b * NP, row, max_iter)) {{  /* an evaluation error: this problem fails */
      for (int k = 0; k < NZ + 2; ++k) row[k] = NAN;
      row[NZ + 2] = (casadi_real)max_iter;
      failures += 1;
    }}
  }}
  return failures;
}}
"""


def _cache_dir() -> Path:
    return Path(os.environ.get("COOP_AUV_CACHE", Path.home() / ".cache" / "coop_auv"))


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def _source(funcs: IterationFunctions, nz: int, n_p: int) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("kernel.c", {"with_header": False, "casadi_int": "long long int"})
        for f in funcs.functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        code = Path(tmp, "kernel.c").read_text()
    sizes = [
        max(f.sz_arg() for f in funcs.functions),
        max(f.sz_res() for f in funcs.functions),
        max(f.sz_iw() for f in funcs.functions),
        max(f.sz_w() for f in funcs.functions),
    ]
    nv = funcs.step.size1_in(0)
    driver = _DRIVER.format(
        parallel_batch=PARALLEL_BATCH,
        nv=nv,
        nz=nz,
        np=n_p,
        sz_arg=sizes[0],
        sz_res=sizes[1],
        sz_iw=max(sizes[2], 1),
        sz_w=max(sizes[3], 1),
    )
    return code + driver


def _untrusted(path: Path, follow: bool = False) -> str | None:
    """Why ``path`` may hold someone else's code (a link unless ``follow``, another user's,
    writable by group or others), or ``None``."""
    info = path.stat() if follow else path.lstat()
    if stat.S_ISLNK(info.st_mode):
        return "a symbolic link"
    if info.st_uid != os.getuid():
        return f"owned by uid {info.st_uid}, not {os.getuid()}"
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"writable by group or others (mode {stat.filemode(info.st_mode)})"
    return None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _record(library: Path) -> Path:
    """Where the sha256 of ``library``'s bytes is recorded."""
    return library.with_suffix(".sha256")


def _refusal(library: Path) -> str | None:
    """Why the cached ``library`` must not be loaded, or ``None`` if it may."""
    record = _record(library)
    try:
        for path in (library, record):
            fault = _untrusted(path)
            if fault:
                return f"{path.name} is {fault}"
        if _sha256(library).encode() != record.read_bytes().strip():
            return "its content is not the recorded build's (sha256)"
    except OSError as error:
        return f"unreadable: {error}"
    return None


def _private_cache() -> Path | None:
    """The cache directory, created ``0700``; ``None`` (warned) where it cannot be made or trusted."""
    directory = _cache_dir()
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        fault = _untrusted(directory, follow=True)
    except OSError as error:
        fault = f"not usable: {error}"
    if fault is None:
        return directory
    warnings.warn(f"fast backend: not using the kernel cache {directory} ({fault}); building privately", stacklevel=4)
    return None


def _build(source: str, compiler: str, target: Path) -> ctypes.CDLL:
    """Compile ``source`` into a fresh file, load it, then publish it as ``target`` with its hash
    recorded (atomically, so that parallel processes may race safely: a record and a library of
    two builds do not match, and the next load rebuilds). A fresh file, because a process that
    has loaded a path gets that library again for it."""
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp, "kernel.c")
        src.write_text(source)
        lib = Path(tmp, "kernel.so")
        base = [compiler, "-O3", "-fPIC", "-shared", "-Wl,-Bsymbolic", str(src), "-o", str(lib), "-lm"]
        # OpenMP when the compiler has it; a plain serial build otherwise
        if subprocess.run(base + ["-fopenmp"], capture_output=True).returncode:
            subprocess.run(base, check=True, capture_output=True)
        loaded = _load(lib)
        record = Path(tmp, "kernel.sha256")
        record.write_text(_sha256(lib))
        lib.chmod(0o755)  # whatever the umask: a group-writable build would be refused next time
        record.chmod(0o644)
        os.replace(record, _record(target))
        os.replace(lib, target)  # a loaded library stays mapped when its file moves or goes
    return loaded


def _load(library: Path) -> ctypes.CDLL:
    """The kernel's entry point of ``library``, typed; ``OSError`` if it does not load."""
    lib = ctypes.CDLL(str(library))
    try:
        run = lib.coop_auv_run
    except AttributeError as error:
        raise OSError(f"{library.name}: no coop_auv_run ({error})") from None
    run.restype = ctypes.c_int
    ptr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    run.argtypes = [ctypes.c_longlong, ctypes.c_longlong, ptr, ptr, ptr]
    return lib


def _library(source: str, compiler: str) -> ctypes.CDLL:
    """The compiled ``source``: the trusted cached library, or a new build (in the cache, or in a
    private temporary directory if the cache is not private); raises if building or loading fails."""
    cache = _private_cache()
    if cache is None:
        with tempfile.TemporaryDirectory() as tmp:
            return _build(source, compiler, Path(tmp, "kernel.so"))
    target = cache / f"kernel_{hashlib.sha256(source.encode()).hexdigest()[:20]}.so"
    if os.path.lexists(_record(target)):  # a library without a record (an older cache's) is rebuilt silently
        refusal = _refusal(target)
        if refusal is None:
            try:
                return _load(target)
            except OSError as error:
                refusal = f"it does not load: {error}"
        warnings.warn(f"fast backend: refusing the cached kernel {target} ({refusal}); rebuilding it", stacklevel=3)
    return _build(source, compiler, target)


class Kernel:
    """Batched ``init -> step* -> finish`` of one problem shape.

    ``run(z0, p, max_iter)`` takes ``(B, n_z)`` guesses and ``(B, n_p)`` parameters and returns
    ``(z, max_g, cost, iterations)``; ``iterations == max_iter`` means not converged, and a problem
    whose evaluation failed has NaN in ``z``. If compiling or loading fails the kernel warns and
    runs on CasADi's virtual machine.
    """

    def __init__(self, funcs: IterationFunctions, compile: bool = True) -> None:
        self.funcs = funcs
        self.nz = funcs.init.size1_in(0)
        self.n_p = funcs.init.size1_in(1)
        compiler = _compiler() if compile else None
        self._lib = None
        if compiler is not None:
            try:
                self._lib = _library(_source(funcs, self.nz, self.n_p), compiler)
            except (subprocess.CalledProcessError, OSError) as error:
                warnings.warn(f"fast backend: the compiled kernel failed ({error}); using CasADi's VM", stacklevel=2)

    @property
    def compiled(self) -> bool:
        return self._lib is not None

    def run(self, z0: np.ndarray, p: np.ndarray, max_iter: int):
        b = z0.shape[0]
        if self._lib is not None:
            out = np.empty((b, self.nz + 3))
            z0c, pc = np.ascontiguousarray(z0, float), np.ascontiguousarray(p, float)
            self._lib.coop_auv_run(b, max_iter, z0c, pc, out)  # a failed problem's row is NaN
            return out[:, : self.nz], out[:, self.nz], out[:, self.nz + 1], out[:, self.nz + 2].astype(int)
        return self._run_virtual(z0, p, max_iter)

    def _run_virtual(self, z0, p, max_iter):
        b = z0.shape[0]
        init, step, finish = (f.map(b) for f in self.funcs.functions)
        pt = ca.DM(p.T)
        v = init(ca.DM(z0.T), pt)
        iterations = np.full(b, max_iter)
        for it in range(max_iter):
            v, done = step(v, pt)
            done = np.asarray(done).ravel() > 0.5
            iterations = np.where(done & (iterations == max_iter), it, iterations)
            if done.all():
                break
        z, max_g, cost = finish(v, pt)
        return np.asarray(z).T, np.asarray(max_g).ravel(), np.asarray(cost).ravel(), iterations
