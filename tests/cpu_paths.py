"""Settings that force numpy and OpenBLAS onto their AVX2 code paths, on any x86-64 CPU.

Files generated here (the primitives) must not depend on which CPU made them: a file committed
from a CPU without AVX-512 has to pass on one with it, and the other way round. ``.ci/run``
therefore runs the tests marked ``regenerates`` a second time with :func:`forced_avx2_env`, so
each CPU class is checked against a file made with the other's kernels; tests that compare the
two code paths directly start a child process with it.

``python -m tests.cpu_paths`` prints the settings as ``export`` lines for a shell; ``--show``
prints what numpy dispatches to under the current environment.

* ``NPY_DISABLE_CPU_FEATURES``: numpy 2.x dispatches on feature *groups* (``__cpu_dispatch__``
  is ``X86_V3 X86_V4 AVX512_ICL AVX512_SPR`` for the 2.4 wheels, over the ``X86_V2`` baseline).
  What it does with a name depends on the name (numpy/_core/src/common/npy_cpu_features.c,
  checked against numpy 2.4.6's binary): a dispatched group the CPU has is switched off; a
  dispatched group the CPU lacks is skipped silently (only ``NPY_ENABLE_CPU_FEATURES`` errors on
  that); a name that is not dispatched (e.g. ``AVX512F``) gives an ``ImportWarning``, hidden by
  default, so the setting silently does nothing; a *baseline* feature is a ``RuntimeError`` at
  import. So we name exactly the dispatched groups above AVX2 (``X86_V4`` and the ``AVX512_*``
  ones) that this CPU has: nothing is ever refused, and on an AMD CPU without AVX-512 the list is
  empty and the variable is left unset (its kernels already are the AVX2 ones).
* ``OPENBLAS_CORETYPE=Haswell``: OpenBLAS's AVX2 kernels (the numpy wheels bundle a
  DYNAMIC_ARCH OpenBLAS that honours it). Only set when the CPU has AVX2: Haswell kernels on an
  older CPU would die of SIGILL.
"""

from __future__ import annotations

import shlex
import sys


def forced_avx2_env() -> dict[str, str]:
    """Environment variables (name → value) that put this process's children on AVX2 kernels."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    above_avx2 = [f for f in __cpu_dispatch__ if (f == "X86_V4" or f.startswith("AVX512")) and __cpu_features__.get(f)]
    env: dict[str, str] = {}
    if above_avx2:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(above_avx2)
    if __cpu_features__.get("AVX2"):
        env["OPENBLAS_CORETYPE"] = "Haswell"
    return env


def dispatched() -> list[str]:
    """The dispatched numpy feature groups enabled in this process."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def main(argv: list[str]) -> int:
    if argv == ["--show"]:
        print(f"numpy dispatches to: {' '.join(dispatched()) or 'the baseline only'}")
        return 0
    for name, value in forced_avx2_env().items():
        print(f"export {name}={shlex.quote(value)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
