"""Per-primitive recognition tables built from the sampled mixture space, cached on disk.

For every DOF d the samples (M mixing points × Ts times) are histogrammed over
(time bin b, value cell c), cells of width w = ε / cells_per_epsilon starting at ``lo[d]``:

* ``prefix[d, b, c]`` (int32): number of samples with bin < b and cell < c — a 2-D prefix sum,
  so the sample count of any run of bins × cell range costs four loads. The probability mass of
  [x − ε, x + ε] integrates the histogram density (uniform within a cell), as §V-A prescribes.
* ``bits[d, c, 0]`` (uint64[W]): the time bins in which cell c holds a sample; ``bits[d, c, 1]``
  and ``bits[d, c, 2]`` the unions over the 2s and 2s + 1 cells from c (s = cells_per_epsilon),
  side by side, so the time set of a value x ± ε (which covers 2s or 2s + 1 cells) is a single
  load from one cache line.

Usage::

    tables = load_or_build(primitive, epsilon=np.radians(0.75), settings=SamplingSettings())
    tables.nbytes, tables.build_s
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.primitive import Primitive
from shared.recognition.sampling import SamplingSettings, sample_mixture_space

log = logging.getLogger(__name__)

#: Bump when the table layout or its math changes: old cache files are then rebuilt.
TABLE_FORMAT = 2
DEFAULT_CACHE_DIR = Path(__file__).resolve().parents[2] / ".cache" / "recognition"

# Layout of the float64 parameter vector handed to the kernels (one cheap argument).
P_J, P_B, P_W, P_C, P_SPAN, P_INV_W, P_EPS, P_LOG_UNIFORM, P_PER_BIN, P_LOG_FLOOR, P_NBITS = range(11)
P_LO = 16  # lo[d] for d in range(j) starts here

#: log of the smallest positive double: a zero histogram mass is rounded up to it so that
#: every result stays finite; one such variable still drives P(C|X) to 0 for n·j < ~120.
LOG_FLOOR = math.log(5e-324)


def log_uniform(epsilon: float) -> float:
    """log P(x ± ε | uniform over [−2π, 2π]) = log(2ε / 4π) = log(ε / 2π): the paper's base."""
    return math.log(epsilon / (2.0 * math.pi))


@dataclass
class Tables:
    """The recognition tables of one primitive (see module docstring)."""

    key: str
    dofs: list[str]
    epsilon: float
    settings: SamplingSettings
    lo: np.ndarray  # (j,) value of the lower edge of cell 0, per DOF
    inv_w: float  # 1 / cell width
    cells: int  # cells per DOF (padded to the widest DOF)
    prefix: np.ndarray  # int32 (j, B + 1, cells + 1)
    bits: np.ndarray  # uint64 (j, cells, 3, W)
    par: np.ndarray  # float64 parameter vector, layout P_*
    build_s: float = 0.0

    def __post_init__(self) -> None:
        # One uint64 buffer holds bits then prefix (as int32 pairs), and the two arrays become
        # views of it: the kernels take (par, tab), two arguments instead of three, which is a
        # measurable share of an incremental call's dispatch cost.
        nbits = self.bits.size
        nprefix = self.prefix.size
        tab = np.zeros(nbits + (nprefix + 1) // 2, dtype=np.uint64)
        tab[:nbits] = self.bits.ravel()
        tab[nbits:].view(np.int32)[:nprefix] = self.prefix.ravel()
        self.tab = tab
        self.bits = tab[:nbits].reshape(self.bits.shape)
        self.prefix = tab[nbits:].view(np.int32)[:nprefix].reshape(self.prefix.shape)
        self.par[P_NBITS] = nbits

    @property
    def nbytes(self) -> int:
        return int(self.tab.nbytes + self.par.nbytes)

    @property
    def per_bin(self) -> int:
        return self.settings.mix_samples * self.settings.samples_per_bin


def cache_key(primitive: Primitive, epsilon: float, settings: SamplingSettings) -> str:
    blob = json.dumps(
        {"format": TABLE_FORMAT, "primitive": primitive.content_hash, "epsilon": repr(float(epsilon)),
         "settings": settings.as_dict()},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def build_tables(primitive: Primitive, epsilon: float, settings: SamplingSettings) -> Tables:
    """Sample the mixture space and build the tables (no cache)."""
    t0 = time.perf_counter()
    _, _, values = sample_mixture_space(primitive, settings)
    tables = tables_from_samples(values, epsilon, settings, dofs=list(primitive.dofs),
                                 key=cache_key(primitive, epsilon, settings))
    tables.build_s = time.perf_counter() - t0
    return tables


def grid_for(values: np.ndarray, epsilon: float, settings: SamplingSettings) -> tuple[np.ndarray, float, int]:
    """Cell grid (lo per DOF, 1 / width, cell count) covering every sample with 2 cells + ε to spare."""
    inv_w = settings.cells_per_epsilon / epsilon
    w = 1.0 / inv_w
    vmin = values.min(axis=(0, 1))
    vmax = values.max(axis=(0, 1))
    lo = vmin - epsilon - 2.0 * w
    cells = int(np.ceil(((vmax + epsilon + 2.0 * w) - lo) * inv_w).max())
    return np.ascontiguousarray(lo), float(inv_w), cells


def tables_from_samples(values: np.ndarray, epsilon: float, settings: SamplingSettings, *,
                        dofs: list[str], key: str = "") -> Tables:
    """Tables from sampled angles (M, Ts, j); Ts = time_bins × samples_per_bin."""
    m, ts, j = values.shape
    nb, r, span = settings.time_bins, settings.samples_per_bin, 2 * settings.cells_per_epsilon
    if ts != nb * r:
        raise ValueError(f"values have {ts} time samples, settings expect {nb * r}")
    if not np.all(np.isfinite(values)):
        raise ValueError("mixture-space samples contain NaN or inf")
    lo, inv_w, cells = grid_for(values, epsilon, settings)
    bins = np.repeat(np.arange(nb), r)  # (Ts,)
    prefix = np.zeros((j, nb + 1, cells + 1), dtype=np.int32)
    occ = np.zeros((j, cells, nb), dtype=bool)
    for d in range(j):
        cell = np.floor((values[:, :, d] - lo[d]) * inv_w).astype(np.int64)
        np.clip(cell, 0, cells - 1, out=cell)
        hist = np.bincount((bins[None, :] * cells + cell).ravel(), minlength=nb * cells).reshape(nb, cells)
        prefix[d, 1:, 1:] = hist.cumsum(axis=0).cumsum(axis=1)
        occ[d] = (hist > 0).T
    # Pack bins into little-endian uint64 words: bit b % 64 of word b // 64.
    occ_bits = np.packbits(occ, axis=-1, bitorder="little").view("<u8").astype(np.uint64)  # (j, cells, W)
    win = occ_bits.copy()
    for k in range(1, span):
        win[:, : cells - k] |= occ_bits[:, k:]
    win1 = win.copy()  # 2s + 1 cells
    win1[:, : cells - span] |= occ_bits[:, span:]
    bits = np.ascontiguousarray(np.stack([occ_bits, win, win1], axis=2))
    par = np.zeros(P_LO + j)
    par[P_J], par[P_B], par[P_W], par[P_C], par[P_SPAN] = j, nb, nb // 64, cells, span
    par[P_INV_W], par[P_EPS], par[P_LOG_UNIFORM] = inv_w, epsilon, log_uniform(epsilon)
    par[P_PER_BIN], par[P_LOG_FLOOR] = m * r, LOG_FLOOR
    par[P_LO:] = lo
    return Tables(key=key, dofs=list(dofs), epsilon=float(epsilon), settings=settings, lo=lo, inv_w=inv_w,
                  cells=cells, prefix=prefix, bits=bits, par=par)


def _cache_path(cache_dir: Path, name: str, key: str) -> Path:
    return cache_dir / f"{name}-{key[:20]}.npz"


def load_or_build(primitive: Primitive, epsilon: float, settings: SamplingSettings,
                  cache_dir: Path | None = None) -> tuple[Tables, bool]:
    """Tables from the cache if a valid file exists, else built and saved. Returns (tables, loaded)."""
    cache_dir = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    key = cache_key(primitive, epsilon, settings)
    path = _cache_path(cache_dir, primitive.name, key)
    if path.exists():
        try:
            return _load(path, key, primitive, epsilon, settings), True
        except Exception as exc:  # a corrupt or foreign file is rebuilt, never trusted
            log.warning("recognition cache %s unusable (%s); rebuilding", path, exc)
    tables = build_tables(primitive, epsilon, settings)
    try:
        _save(path, tables)
    except OSError as exc:
        log.warning("cannot write recognition cache %s: %s", path, exc)
    return tables, False


def _save(path: Path, tables: Tables) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"key": tables.key, "dofs": tables.dofs, "build_s": tables.build_s})
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, meta=np.array(meta), lo=tables.lo, prefix=np.ascontiguousarray(tables.prefix),
                 bits=np.ascontiguousarray(tables.bits), par=tables.par)
    os.replace(tmp, path)


def _load(path: Path, key: str, primitive: Primitive, epsilon: float, settings: SamplingSettings) -> Tables:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta["key"] != key or meta["dofs"] != list(primitive.dofs):
            raise ValueError("cache key or DOF list does not match")
        par = np.ascontiguousarray(z["par"], dtype=np.float64)
        prefix = np.ascontiguousarray(z["prefix"], dtype=np.int32)
        bits = np.ascontiguousarray(z["bits"], dtype=np.uint64)
        lo = np.ascontiguousarray(z["lo"], dtype=np.float64)
    j, nb, cells = len(primitive.dofs), settings.time_bins, int(par[P_C])
    if prefix.shape != (j, nb + 1, cells + 1) or bits.shape != (j, cells, 3, nb // 64) or par.shape != (P_LO + j,):
        raise ValueError("array shapes do not match the settings")
    return Tables(key=key, dofs=list(primitive.dofs), epsilon=float(epsilon), settings=settings, lo=lo,
                  inv_w=float(par[P_INV_W]), cells=cells, prefix=prefix, bits=bits, par=par,
                  build_s=float(meta.get("build_s", 0.0)))
