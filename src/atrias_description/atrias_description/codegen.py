"""Compile a CasADi function to C once and call it through ctypes.

CasADi's own Python call path costs ~100 us per evaluation of the pinned-model terms, too much
for a 1 kHz loop; the generated C called through ctypes takes a few microseconds. The shared
object is cached under ~/.cache/atrias (or $ATRIAS_CACHE) keyed by the hash of the generated
source, so it is compiled once per machine and parameter set. Without a C compiler the CasADi
function is used as it is (same numbers, slower).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np


def cache_dir() -> Path:
    return Path(os.environ.get("ATRIAS_CACHE", Path.home() / ".cache" / "atrias"))


class CompiledFunction:
    """Callable returning dense NumPy arrays; falls back to CasADi evaluation."""

    def __init__(self, function: ca.Function):
        inputs = function.sx_in()
        outputs = [ca.densify(o) for o in function.call(inputs)]
        self.function = ca.Function(function.name(), inputs, outputs)
        self.name = self.function.name()
        self.in_sizes = [self.function.size_in(i) for i in range(self.function.n_in())]
        self.out_shapes = [self.function.size_out(i) for i in range(self.function.n_out())]
        self.compiled = False
        try:
            self._load(self._build())
            self.compiled = True
        except (OSError, subprocess.CalledProcessError, FileNotFoundError):
            self.compiled = False

    def _build(self) -> Path:
        compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
        if compiler is None:
            raise FileNotFoundError("no C compiler")
        with tempfile.TemporaryDirectory() as tmp:
            generator = ca.CodeGenerator(f"{self.name}.c", {"with_header": False})
            generator.add(self.function)
            generator.generate(tmp + os.sep)
            source = Path(tmp, f"{self.name}.c").read_text()
            digest = hashlib.sha256(source.encode()).hexdigest()[:16]
            target = cache_dir() / f"{self.name}_{digest}.so"
            if not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                c_file = Path(tmp, f"{self.name}.c")
                partial = target.with_suffix(f".{os.getpid()}.tmp")
                subprocess.run([compiler, "-O2", "-shared", "-fPIC", "-o", str(partial), str(c_file)],
                               check=True, capture_output=True)
                os.replace(partial, target)
        return target

    def _load(self, path: Path):
        lib = ctypes.CDLL(str(path))
        self._fn = getattr(lib, self.name)
        self._fn.restype = ctypes.c_int
        f = self.function
        self._inputs = [np.zeros(int(np.prod(size))) for size in self.in_sizes]
        self._outputs = [np.zeros(int(np.prod(shape))) for shape in self.out_shapes]
        double_p = ctypes.POINTER(ctypes.c_double)
        self._arg = (double_p * max(f.sz_arg(), 1))()
        self._res = (double_p * max(f.sz_res(), 1))()
        for i, buf in enumerate(self._inputs):
            self._arg[i] = buf.ctypes.data_as(double_p)
        for i, buf in enumerate(self._outputs):
            self._res[i] = buf.ctypes.data_as(double_p)
        self._iw = (ctypes.c_longlong * max(f.sz_iw(), 1))()
        self._w = (ctypes.c_double * max(f.sz_w(), 1))()
        self._lib = lib  # keep loaded

    def __call__(self, *args):
        if not self.compiled:
            values = self.function(*args)
            values = values if isinstance(values, tuple) else (values,)
            results = tuple(np.asarray(v).ravel() if shape[1] == 1 else np.asarray(v)
                            for v, shape in zip(values, self.out_shapes))
            return results if len(results) > 1 else results[0]
        for buf, value in zip(self._inputs, args):
            buf[:] = np.ravel(value, order="F")
        if self._fn(self._arg, self._res, self._iw, self._w, 0) != 0:
            raise RuntimeError(f"compiled {self.name} failed")
        # Column vectors come back 1-D, matrices in their shape.
        results = tuple(buf.copy() if shape[1] == 1 else buf.reshape(shape, order="F").copy()
                        for buf, shape in zip(self._outputs, self.out_shapes))
        return results if len(results) > 1 else results[0]
