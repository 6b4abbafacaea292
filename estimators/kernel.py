"""Running the fast solver's iteration over a batch: compiled C, or CasADi's virtual machine.

:class:`Kernel` iterates ``step`` from ``init`` until each problem is done (or ``max_iter``) and
then calls ``finish``. With a C compiler on the machine (``cc``, or ``$CC``), the CasADi functions
are generated as C, a small driver loops over the batch (in parallel with OpenMP where the
compiler has it, for batches of at least ``PARALLEL_BATCH`` problems), and the shared library is
cached under ``$COOP_AUV_CACHE`` (default ``~/.cache/coop_auv``) by the hash of its source.
Without a compiler the same functions run on CasADi's virtual machine, mapped over the batch:
slower, same results.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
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


def _build(source: str, compiler: str) -> Path:
    """Compile ``source`` into the cache (atomically, so parallel processes may race safely)."""
    digest = hashlib.sha256(source.encode()).hexdigest()[:20]
    target = _cache_dir() / f"kernel_{digest}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp, "kernel.c")
        src.write_text(source)
        lib = Path(tmp, "kernel.so")
        base = [compiler, "-O2", "-fPIC", "-shared", "-Wl,-Bsymbolic", str(src), "-o", str(lib), "-lm"]
        # OpenMP when the compiler has it; a plain serial build otherwise
        if subprocess.run(base + ["-fopenmp"], capture_output=True).returncode:
            subprocess.run(base, check=True, capture_output=True)
        os.replace(lib, target)
    return target


class Kernel:
    """Batched ``init -> step* -> finish`` of one problem shape.

    ``run(z0, p, max_iter)`` takes ``(B, n_z)`` guesses and ``(B, n_p)`` parameters and returns
    ``(z, max_g, cost, iterations)``; ``iterations == max_iter`` means not converged, and a problem
    whose evaluation failed has NaN in ``z``. If compiling fails the kernel warns and runs on
    CasADi's virtual machine.
    """

    def __init__(self, funcs: IterationFunctions, compile: bool = True) -> None:
        self.funcs = funcs
        self.nz = funcs.init.size1_in(0)
        self.n_p = funcs.init.size1_in(1)
        compiler = _compiler() if compile else None
        self._lib = None
        if compiler is not None:
            try:
                library = _build(_source(funcs, self.nz, self.n_p), compiler)
            except (subprocess.CalledProcessError, OSError) as error:
                warnings.warn(f"fast backend: compiling the kernel failed ({error}); using CasADi's VM", stacklevel=2)
                return
            self._lib = ctypes.CDLL(str(library))
            self._lib.coop_auv_run.restype = ctypes.c_int
            ptr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
            self._lib.coop_auv_run.argtypes = [ctypes.c_longlong, ctypes.c_longlong, ptr, ptr, ptr]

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
