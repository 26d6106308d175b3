"""The primitive model (paper §III): a behavior as a few exemplar trajectories, and its JSON file.

A primitive file is diffable JSON validated by :class:`Primitive` (pydantic); its JSON Schema is
committed at ``shared/schemas/primitive.schema.json``. Every exemplar stores, per DOF, the
``rbf_count`` coefficients of eqs. 1–6, its adverb point (e.g. the effector's target xyz) and its
duration; variations come from :mod:`shared.interpolation`.

Usage::

    jab = Primitive.load("models/primitives/jab.json")
    coeffs, duration = jab.variation([0.45, -0.1, 1.45])    # (dofs, k), seconds
    angles = jab.trajectory([0.45, -0.1, 1.45], t=np.linspace(0, 1, 50))  # (50, dofs)
"""

from __future__ import annotations

import hashlib
import json
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared import rbf
from shared.interpolation import AdverbInterpolator
from shared.jsonmodel import load_json_model, parse_json_model

NAME_PATTERN = r"^[a-z][a-z0-9_]*$"
PRIMITIVE_FORMAT = "ares-primitive"
#: Two primitive files describe the same movements when their joint angles agree within this
#: on a dense time grid (see Primitive.differences); their RBF coefficients need not agree.
TRAJECTORY_TOL_RAD = 1e-6
DENSE_SAMPLES = 401
#: Where the committed primitive files live; commands take a name from here or any path.
PRIMITIVES_DIR = Path(__file__).resolve().parents[1] / "models" / "primitives"
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class PrimitiveFileError(ValueError):
    """A primitive file that cannot be read or does not validate; the message names the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Adverb(_Strict):
    """One mixing parameter and the range its exemplars span."""

    name: str = Field(pattern=NAME_PATTERN, description="e.g. target_x")
    min: FiniteFloat
    max: FiniteFloat
    unit: str = Field(default="m", description="unit of the adverb, e.g. m for a target position")

    @model_validator(mode="after")
    def _ordered(self) -> Adverb:
        if self.max < self.min:
            raise ValueError(f"max ({self.max}) is below min ({self.min})")
        return self


class Exemplar(_Strict):
    """One recorded or authored instance of the behavior."""

    adverbs: list[FiniteFloat] = Field(description="adverb values, in the order of Primitive.adverbs")
    duration_s: FiniteFloat = Field(gt=0, description="duration of the movement in seconds")
    coefficients: list[list[FiniteFloat]] = Field(description="[dof][k] RBF coefficients, radians")
    source: str = Field(default="", description="where the exemplar came from (script, mocap file and frames)")


class Precondition(_Strict):
    """The posture a primitive must start from (§IV-B)."""

    posture: str = Field(default="guard", pattern=NAME_PATTERN, description="name of the posture")
    joints: dict[str, FiniteFloat] = Field(default_factory=dict, description="DOF name -> angle (rad)")
    tolerance_rad: FiniteFloat = Field(default=0.05, gt=0, description="max |error| per DOF to count as achieved")


class Primitive(_Strict):
    """A perceptuo-motor primitive: exemplars of one behavior over a set of DOFs."""

    format: Literal["ares-primitive"] = PRIMITIVE_FORMAT
    schema_version: Literal[1] = 1
    name: str = Field(pattern=NAME_PATTERN)
    version: int = Field(default=1, ge=1)
    description: str = ""
    robot: str = Field(default="ares", description="robot model the DOF names refer to")
    dofs: list[str] = Field(min_length=1, description="DOF (hinge) names, in coefficient order")
    rbf_count: int = Field(default=rbf.DEFAULT_RBF_COUNT, ge=2, le=1000)
    effector: str | None = Field(default=None, description="site whose position the adverbs describe")
    adverbs: list[Adverb] = Field(min_length=1)
    exemplars: list[Exemplar] = Field(min_length=2)
    precondition: Precondition = Field(default_factory=Precondition)

    @field_validator("dofs")
    @classmethod
    def _unique_dofs(cls, dofs: list[str]) -> list[str]:
        seen: set[str] = set()
        for d in dofs:
            if d in seen:
                raise ValueError(f"DOF {d!r} is listed twice")
            seen.add(d)
        return dofs

    @model_validator(mode="after")
    def _shapes(self) -> Primitive:
        names = [a.name for a in self.adverbs]
        if len(set(names)) != len(names):
            raise ValueError(f"adverbs: duplicate adverb names in {names}")
        for i, ex in enumerate(self.exemplars):
            if len(ex.adverbs) != len(self.adverbs):
                raise ValueError(
                    f"exemplars.{i}.adverbs: {len(ex.adverbs)} values for {len(self.adverbs)} adverbs {names}"
                )
            if len(ex.coefficients) != len(self.dofs):
                raise ValueError(f"exemplars.{i}.coefficients: {len(ex.coefficients)} rows for {len(self.dofs)} dofs")
            for d, row in enumerate(ex.coefficients):
                if len(row) != self.rbf_count:
                    raise ValueError(
                        f"exemplars.{i}.coefficients.{d} ({self.dofs[d]}): {len(row)} values, rbf_count is {self.rbf_count}"
                    )
            for a, (value, adverb) in enumerate(zip(ex.adverbs, self.adverbs)):
                if not (adverb.min - 1e-9 <= value <= adverb.max + 1e-9):
                    raise ValueError(
                        f"exemplars.{i}.adverbs.{a} ({adverb.name}={value}) is outside [{adverb.min}, {adverb.max}]"
                    )
        return self

    # ----------------------------------------------------------------------------------- I/O
    @classmethod
    def load(cls, path: str | Path) -> Primitive:
        kind = file_format(Path(path))
        if kind is not None and kind != PRIMITIVE_FORMAT:  # e.g. the guard posture: one line, not a field dump
            raise PrimitiveFileError(f"{path}: an {kind} file, not a primitive (format {PRIMITIVE_FORMAT!r})")
        return load_json_model(cls, path, PrimitiveFileError)

    @classmethod
    def from_json(cls, text: str | bytes, origin: str = "<primitive>") -> Primitive:
        return parse_json_model(cls, text, origin, PrimitiveFileError)

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), indent=1) + "\n"

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(self.to_json(), encoding="utf-8")
        tmp.replace(path)
        return path

    @cached_property
    def content_hash(self) -> str:
        """SHA-256 of the canonical JSON: the cache key of anything derived from this model.

        A cache key only, not an identity of the movement: the coefficients of the
        ill-conditioned fit (eqs. 1–6) carry rounding noise, so the same movement fitted on
        another CPU hashes differently (and rebuilds its caches). Compare movements with
        :meth:`differences`.
        """
        canonical = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()

    def differences(self, other: Primitive, tol_rad: float = TRAJECTORY_TOL_RAD,
                    samples: int = DENSE_SAMPLES) -> list[str]:
        """What makes ``other`` a different primitive from this one (empty: the same movements).

        Everything but the numbers of the fit must be equal exactly (names, DOFs, adverbs and
        their ranges, exemplar adverbs, durations, sources, precondition posture and DOFs);
        precondition angles and tolerance within ``tol_rad``; and the joint angles within
        ``tol_rad`` on ``samples`` normalized times, for every exemplar and at the interpolated
        adverb points of :meth:`probe_points` (durations there within 1e-9 s). Coefficients are
        not compared: the fit is ill-conditioned (κ ≈ 8e9), so the same trajectory has many
        coefficient vectors, and another CPU's BLAS picks another one.
        """
        found: list[str] = []
        mine, theirs = self._metadata(), other._metadata()
        for key in sorted(set(mine) | set(theirs)):
            if mine.get(key) != theirs.get(key):
                found.append(f"{key}: {mine.get(key)!r} != {theirs.get(key)!r}")
        shape = ("dofs", "rbf_count", "exemplars.length")
        if any(mine.get(k) != theirs.get(k) for k in shape):
            return found  # trajectories of different shapes cannot be compared
        angles = {f"joints.{dof}": (v, other.precondition.joints[dof]) for dof, v in self.precondition.joints.items()}
        angles["tolerance_rad"] = (self.precondition.tolerance_rad, other.precondition.tolerance_rad)
        for name, (a, b) in angles.items():
            if not abs(a - b) <= tol_rad:
                found.append(f"precondition.{name}: {a!r} != {b!r} (|Δ| = {abs(a - b):.2e} rad > {tol_rad:g})")
        t = np.linspace(0.0, 1.0, samples)
        for i in range(len(self.exemplars)):
            found += self._trajectory_gap(f"exemplars.{i}", self.exemplar_trajectory(i, t),
                                          other.exemplar_trajectory(i, t), t, tol_rad)
        for point in self.probe_points():
            where = f"interpolated at {np.round(point, 6).tolist()}"
            (c1, d1), (c2, d2) = self.variation(point), other.variation(point)
            found += self._trajectory_gap(where, rbf.evaluate(c1, t), rbf.evaluate(c2, t), t, tol_rad)
            if not abs(d1 - d2) <= 1e-9:
                found.append(f"{where}: duration {d1!r} s != {d2!r} s")
        return found

    def probe_points(self) -> np.ndarray:
        """Adverb points (1 + 2^S, S) inside the exemplars' span: its centre and the 2^S points at
        a quarter and three quarters of each axis (they coincide along a degenerate axis)."""
        lo, hi = self.interpolator.lower, self.interpolator.upper
        corners = np.array(np.meshgrid(*[[0.25, 0.75]] * len(lo), indexing="ij")).reshape(len(lo), -1).T
        fractions = np.vstack([np.full(len(lo), 0.5), corners])
        return lo + fractions * (hi - lo)

    def _metadata(self) -> dict[str, object]:
        """Every field as a flat dict, without the fit's coefficients and the precondition angles."""
        data = self.model_dump(mode="json")
        for ex in data["exemplars"]:
            ex.pop("coefficients")
        data["precondition"]["joints"] = sorted(data["precondition"]["joints"])  # the names only
        data["precondition"].pop("tolerance_rad")  # an angle: compared within tol_rad
        flat: dict[str, object] = {}

        def walk(prefix: str, value: object) -> None:
            if isinstance(value, dict):
                for k, v in value.items():
                    walk(f"{prefix}.{k}" if prefix else k, v)
            elif isinstance(value, list) and value and isinstance(value[0], dict):
                flat[f"{prefix}.length"] = len(value)
                for i, v in enumerate(value):
                    walk(f"{prefix}.{i}", v)
            else:
                flat[prefix] = value

        walk("", data)
        return flat

    def _trajectory_gap(self, where: str, a: np.ndarray, b: np.ndarray, t: np.ndarray, tol_rad: float) -> list[str]:
        delta = np.abs(a - b)
        worst = np.unravel_index(int(np.argmax(delta)), delta.shape)
        if np.all(delta <= tol_rad):
            return []
        return [f"{where}: joint angles differ by up to {delta[worst]:.2e} rad > {tol_rad:g} "
                f"({self.dofs[worst[1]]} at t = {t[worst[0]]:.4f})"]

    # ---------------------------------------------------------------------------------- math
    @property
    def adverb_names(self) -> list[str]:
        return [a.name for a in self.adverbs]

    @property
    def adverb_ranges(self) -> np.ndarray:
        """(S, 2) array of [min, max] per adverb."""
        return np.array([[a.min, a.max] for a in self.adverbs])

    @cached_property
    def coefficient_array(self) -> np.ndarray:
        """(exemplars, dofs, k) coefficients."""
        return np.array([ex.coefficients for ex in self.exemplars], dtype=np.float64)

    @cached_property
    def exemplar_adverbs(self) -> np.ndarray:
        return np.array([ex.adverbs for ex in self.exemplars], dtype=np.float64)

    @cached_property
    def durations(self) -> np.ndarray:
        return np.array([ex.duration_s for ex in self.exemplars], dtype=np.float64)

    @cached_property
    def interpolator(self) -> AdverbInterpolator:
        """Interpolates the flattened coefficients and, as the last value, the duration."""
        n = len(self.exemplars)
        values = np.hstack([self.coefficient_array.reshape(n, -1), self.durations[:, None]])
        return AdverbInterpolator(self.exemplar_adverbs, values, adverb_names=self.adverb_names)

    def variation(self, adverbs: np.ndarray) -> tuple[np.ndarray, float]:
        """Coefficients (dofs, k) and duration (s) of the movement at an adverb point."""
        blended = self.interpolator(np.asarray(adverbs, dtype=np.float64))
        return blended[:-1].reshape(len(self.dofs), self.rbf_count), float(blended[-1])

    def trajectory(self, adverbs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Joint angles (len(t), dofs) at normalized times t of the variation at an adverb point."""
        coeffs, _ = self.variation(adverbs)
        return rbf.evaluate(coeffs, t)

    def exemplar_trajectory(self, index: int, t: np.ndarray) -> np.ndarray:
        return rbf.evaluate(self.coefficient_array[index], t)


def file_format(path: Path) -> str | None:
    """The ``format`` field of a JSON file (``ares-primitive``, ``ares-posture``, …); None if it has none."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data.get("format") if isinstance(data, dict) and isinstance(data.get("format"), str) else None


def primitive_names(directory: Path = PRIMITIVES_DIR) -> list[str]:
    """Names of the primitive files in ``directory`` (postures and other JSON files left out)."""
    if not directory.is_dir():
        return []
    return sorted(p.stem for p in directory.glob("*.json") if file_format(p) == PRIMITIVE_FORMAT)


def resolve_primitive(arg: str, directory: Path = PRIMITIVES_DIR) -> Path:
    """A primitive name (``jab``) or a path to its JSON file -> the file's path."""
    path = Path(arg)
    if path.suffix == ".json" or "/" in arg:
        if not path.is_file():
            raise PrimitiveFileError(f"{path}: no such primitive file")
        return path
    candidate = directory / f"{arg}.json"
    known = ", ".join(primitive_names(directory)) or "none"
    if not candidate.is_file():
        raise PrimitiveFileError(f"no primitive {arg!r} in {directory} (known: {known})")
    kind = file_format(candidate)
    if kind != PRIMITIVE_FORMAT:
        raise PrimitiveFileError(f"{candidate}: {arg!r} is {'an ' + kind if kind else 'a JSON'} file, not a primitive "
                                 f"(primitives: {known})")
    return candidate
