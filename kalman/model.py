"""Linear Gaussian state-space models: record and simulation.

The parameter record, its validation, and simulation.

The model (names as in the project glossary, `docs/glossary.md`)::

    x[t+1] = A_t x[t] + B_t u[t] + b_t + w_t,   w_t ~ N(0, Q_t),   t = 0, ..., T-2
    y[t]   = C_t x[t] + D_t u[t] + d_t + v_t,   v_t ~ N(0, R_t),   t = 0, ..., T-1
    x[0]   ~ N(m0, P0)

with state dimension ``n``, observation dimension ``m`` and (optional) known inputs of dimension ``p``.

Time axes
    Every parameter is either constant or given per time step with a leading time axis. The
    *transition* parameters ``A, B, b, Q`` act between steps and have ``T - 1`` of them (``A[t]`` maps
    ``x[t]`` to ``x[t+1]``); the *observation* parameters ``C, D, d, R`` have ``T``. A matrix parameter is
    per step when it has three dimensions (``(T-1, n, n)`` for ``A``), a vector parameter when it has two
    (``(T-1, n)`` for ``b``). A per-step parameter may also be a list of arrays (one per step), which is
    checked step by step. Inputs ``u`` have ``T`` rows; ``u[T-1]`` enters only through ``D``.

Missing values
    NaN in the observations ``y`` marks a missing value (whole rows or single entries); NaN in a parameter
    is an error.

Examples
--------
>>> import numpy as np
>>> from kalman import LGSSM, simulate
>>> model = LGSSM(A=[[1.0, 1.0], [0.0, 1.0]], C=[[1.0, 0.0]], Q=0.01 * np.eye(2), R=[[1.0]],
...               m0=[0.0, 1.0], P0=np.eye(2))
>>> model.n, model.m, model.p, model.horizon
(2, 1, 0, None)
>>> sim = simulate(model, 50, seed=0)
>>> sim.x.shape, sim.y.shape
((50, 2), (50, 1))
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from fgraph.validate import SYM_RTOL, real_array
from fgraph.exceptions import DimensionError, ParameterError

__all__ = ["LGSSM", "Simulation", "check_count", "check_inputs", "check_observations", "check_tolerance", "psd_sqrt",
           "rng_from", "simulate"]

#: (rank, time axis, psd) of every parameter: rank 2 = matrix, 1 = vector; time axis "trans" has T-1
#: steps, "obs" T steps, None is never time-varying.
_SPEC = {
    "A": (2, "trans", False),
    "B": (2, "trans", False),
    "b": (1, "trans", False),
    "Q": (2, "trans", True),
    "C": (2, "obs", False),
    "D": (2, "obs", False),
    "d": (1, "obs", False),
    "R": (2, "obs", True),
    "m0": (1, None, False),
    "P0": (2, None, True),
}


#: Parameters every model needs (the others default to None: no inputs, no offsets).
_REQUIRED = ("A", "C", "Q", "R", "m0", "P0")


def rng_from(seed) -> np.random.Generator:
    """A random generator from ``seed``: None, a non-negative integer (or sequence of them), or a Generator.

    Raises
    ------
    ParameterError
        For anything else (a string, a negative or fractional number).
    """
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, (bool, np.bool_, float, str, bytes)):
        raise ParameterError(f"seed must be None, a non-negative integer or a numpy Generator, got {seed!r}")
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError):
        raise ParameterError(
            f"seed must be None, a non-negative integer or a numpy Generator, got {seed!r}"
        ) from None


def check_tolerance(value, name: str, *, allow_none: bool = True):
    """A tolerance option: a finite real number ``>= 0`` (or None when ``allow_none``); returns it as float.

    Raises
    ------
    ParameterError
        Naming the option, for strings, bools, NaN, inf or negative numbers.
    """
    if value is None and allow_none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{name} must be a non-negative finite number{' or None' if allow_none else ''}, "
                             f"got {value!r}")
    if not np.isfinite(value) or value < 0:
        raise ParameterError(f"{name} must be a non-negative finite number, got {value!r}")
    return float(value)


def check_count(value, name: str, *, minimum: int = 1) -> int:
    """An iteration or sample count: an integer ``>= minimum`` (not a bool); returns it as int.

    Raises
    ------
    ParameterError
        Naming the option.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < minimum:
        kind = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise ParameterError(f"{name} must be {kind}, got {value!r}")
    return int(value)


def _check_psd_stack(arr: np.ndarray, name: str, per_step: bool) -> np.ndarray:
    """Check symmetric PSD matrices, naming the first bad step."""
    n = arr.shape[-1]
    scale = (
        np.max(np.abs(arr), axis=(-2, -1), keepdims=True) if arr.size else np.zeros(arr.shape[:-2] + (1, 1))
    )
    scale = np.maximum(scale, 1e-300)
    asym = np.abs(arr - np.swapaxes(arr, -1, -2)) > SYM_RTOL * scale
    if np.any(asym):
        where = _first_step(np.any(asym, axis=(-2, -1))) if per_step else ""
        raise ParameterError(
            f"LGSSM parameter {name}{where}: expected a symmetric covariance matrix, got an asymmetric one"
        )
    arr = 0.5 * (arr + np.swapaxes(arr, -1, -2))
    if n == 0:
        return arr
    low = np.linalg.eigvalsh(arr)[..., 0]
    bad = low < -SYM_RTOL * scale[..., 0, 0] * n
    if np.any(bad):
        where = _first_step(bad) if per_step else ""
        lo = float(np.min(low))
        raise ParameterError(
            f"LGSSM parameter {name}{where}: expected a positive semidefinite covariance, "
            f"but it is indefinite (smallest eigenvalue {lo:.3g})"
        )
    return arr


def _first_step(mask: np.ndarray) -> str:
    t = int(np.flatnonzero(np.ravel(mask))[0])
    return f"[{t}] (time step {t})"


def _as_param(value, name: str, rank: int, per_step_ok: bool):
    """Read a parameter; returns ``(array, per_step)``.

    Lists of arrays are per step."""
    if isinstance(value, (list, tuple)) and per_step_ok and len(value) > 0 and np.ndim(value[0]) == rank:
        steps = []
        shape0 = None
        for t, v in enumerate(value):
            a = _read(v, f"{name}[{t}] (time step {t})")
            if a.ndim != rank:
                raise DimensionError(
                    f"LGSSM parameter {name}[{t}] (time step {t}): expected a "
                    f"{'matrix' if rank == 2 else 'vector'}, got shape {a.shape}"
                )
            if shape0 is None:
                shape0 = a.shape
            elif a.shape != shape0:
                raise DimensionError(
                    f"LGSSM parameter {name}[{t}] (time step {t}): expected shape {shape0} "
                    f"like {name}[0], got {a.shape}"
                )
            steps.append(a)
        return np.stack(steps), True
    a = _read(value, name)
    if a.ndim == 0:
        a = a.reshape((1,) * rank)
    if a.ndim == rank:
        return a, False
    if a.ndim == rank + 1 and per_step_ok:
        return a, True
    kind = "matrix" if rank == 2 else "vector"
    allowed = f"a {kind}" + (" or a stack of them with a leading time axis" if per_step_ok else "")
    raise DimensionError(f"LGSSM parameter {name}: expected {allowed}, got an array of shape {a.shape}")


def _read(value, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise ParameterError(f"LGSSM parameter {what}: cannot be read as an array ({exc})") from None
    if arr.dtype == object:
        raise ParameterError(
            f"LGSSM parameter {what}: expected a real numeric array, got an object array "
            f"(ragged per-step values?)"
        )
    if np.iscomplexobj(arr) or arr.dtype.kind not in "fiub":
        raise ParameterError(f"LGSSM parameter {what}: expected a real numeric array, got dtype {arr.dtype}")
    arr = arr.astype(float, copy=False)
    nan = np.isnan(arr)
    if np.any(nan):
        raise ParameterError(
            f"LGSSM parameter {what}: contains NaN{_nan_step(nan)}; NaN marks missing "
            f"values only in the observations y, never in the parameters"
        )
    if np.any(np.isinf(arr)):
        raise ParameterError(f"LGSSM parameter {what}: contains inf values")
    return arr


def _nan_step(nan: np.ndarray) -> str:
    if nan.ndim >= 3 or (nan.ndim == 2 and nan.shape[0] > 0):
        t = int(np.flatnonzero(np.any(nan.reshape(nan.shape[0], -1), axis=1))[0])
        return f" at index {t} of the leading axis"
    return ""


@dataclass(frozen=True, eq=False)
class LGSSM:
    """A linear Gaussian state-space model (validated).

    Parameters
    ----------
    A : array_like, shape (n, n) or (T-1, n, n)
        Transition matrices; ``A[t]`` maps ``x[t]`` to ``x[t+1]``.
    C : array_like, shape (m, n) or (T, m, n)
        Observation matrices.
    Q : array_like, shape (n, n) or (T-1, n, n)
        Transition noise covariances (positive semidefinite).
    R : array_like, shape (m, m) or (T, m, m)
        Observation noise covariances (positive semidefinite).
    m0 : array_like, shape (n,)
        Prior mean of ``x[0]``.
    P0 : array_like, shape (n, n)
        Prior covariance of ``x[0]`` (positive semidefinite).
    B : array_like, shape (n, p) or (T-1, n, p), optional
        Input matrices of the transition.
    b : array_like, shape (n,) or (T-1, n), optional
        Transition offsets.
    D : array_like, shape (m, p) or (T, m, p), optional
        Input matrices of the observation.
    d : array_like, shape (m,) or (T, m), optional
        Observation offsets.

    Attributes
    ----------
    n, m, p : int
        State, observation and input dimensions (``p = 0`` without inputs).
    horizon : int or None
        The number of time steps ``T`` the per-step parameters imply (None when all are constant).
    per_step : frozenset of str
        Names of the parameters given per time step.

    Raises
    ------
    DimensionError
        For shapes that do not fit, naming the parameter (and the time step for per-step lists).
    ParameterError
        For NaN or inf in a parameter, or an asymmetric or indefinite covariance (naming the time step).
    """

    A: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    m0: np.ndarray
    P0: np.ndarray
    B: np.ndarray | None = None
    b: np.ndarray | None = None
    D: np.ndarray | None = None
    d: np.ndarray | None = None
    n: int = field(init=False)
    m: int = field(init=False)
    p: int = field(init=False)
    horizon: int | None = field(init=False)
    per_step: frozenset = field(init=False)

    def __post_init__(self):
        per = set()
        vals = {}
        missing = [k for k in _REQUIRED if getattr(self, k) is None]
        if missing:
            raise ParameterError(f"LGSSM parameters {missing} are None; {list(_REQUIRED)} are required")
        for name, (rank, axis, psd) in _SPEC.items():
            v = getattr(self, name)
            if v is None:
                vals[name] = None
                continue
            arr, is_step = _as_param(v, name, rank, axis is not None)
            if psd:
                arr = _check_psd_stack(arr, name, is_step)
            if is_step:
                per.add(name)
            vals[name] = arr
        n = vals["m0"].shape[-1]
        m = vals["C"].shape[-2]
        p = 0
        for nm in ("B", "D"):
            if vals[nm] is not None:
                if p and vals[nm].shape[-1] != p:
                    raise DimensionError(
                        f"LGSSM parameters B and D take inputs of different dimensions "
                        f"({vals['B'].shape[-1]} and {vals['D'].shape[-1]})"
                    )
                p = vals[nm].shape[-1]
        want = {
            "A": (n, n),
            "B": (n, p),
            "b": (n,),
            "Q": (n, n),
            "C": (m, n),
            "D": (m, p),
            "d": (m,),
            "R": (m, m),
            "m0": (n,),
            "P0": (n, n),
        }
        for name, shape in want.items():
            arr = vals[name]
            if arr is None:
                continue
            inner = arr.shape[1:] if name in per else arr.shape
            if inner != shape:
                what = "per-step shape" if name in per else "shape"
                raise DimensionError(
                    f"LGSSM parameter {name}: expected {what} {shape} (n={n} states from m0, "
                    f"m={m} observations from C), got {inner}"
                )
        horizon = None
        lengths = {}
        for name in per:
            steps = vals[name].shape[0]
            T = steps + 1 if _SPEC[name][1] == "trans" else steps
            lengths[name] = (steps, T)
        if lengths:
            Ts = {T for _, T in lengths.values()}
            if len(Ts) > 1:
                desc = ", ".join(f"{k} has {s} steps (T={T})" for k, (s, T) in sorted(lengths.items()))
                raise DimensionError(
                    f"LGSSM per-step parameters disagree on the horizon: {desc}; transition "
                    f"parameters (A, B, b, Q) have T-1 steps, observation ones (C, D, d, R) T"
                )
            horizon = Ts.pop()
            if horizon < 1:
                raise DimensionError(
                    "LGSSM per-step observation parameters have zero steps: the horizon is 0"
                )
        for name, arr in vals.items():
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "n", int(n))
        object.__setattr__(self, "m", int(m))
        object.__setattr__(self, "p", int(p))
        object.__setattr__(self, "horizon", horizon)
        object.__setattr__(self, "per_step", frozenset(per))

    # ------------------------------------------------------------------ per-step access
    def param(self, name: str, t: int) -> np.ndarray | None:
        """Parameter ``name`` at time step ``t``."""
        v = getattr(self, name)
        if v is None or name not in self.per_step:
            return v
        return v[t]

    def check_horizon(self, T: int) -> int:
        """Check that the model can run ``T >= 1`` steps; return ``T``."""
        if not isinstance(T, (int, np.integer)) or isinstance(T, bool):
            raise ParameterError(f"the horizon T must be an integer, got {T!r}")
        if T < 1:
            raise DimensionError(f"the horizon T must be at least 1, got {T}")
        if self.horizon is not None and T != self.horizon:
            desc = ", ".join(sorted(self.per_step))
            raise DimensionError(
                f"the data have T={T} time steps but the per-step parameters ({desc}) are "
                f"given for T={self.horizon} (transition parameters T-1={self.horizon - 1})"
            )
        return int(T)

    def replace(self, **changes) -> LGSSM:
        """A copy with some parameters replaced (validated again)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        unknown = sorted(set(changes) - set(fields))
        if unknown:
            raise ParameterError(f"LGSSM has no parameter(s) {unknown}; its parameters are {list(fields)}")
        fields.update(changes)
        return LGSSM(**fields)

    def offsets(self, T: int, u=None) -> tuple[np.ndarray, np.ndarray]:
        """Known offsets ``B_t u_t + b_t`` and ``D_t u_t + d_t``.

        Parameters
        ----------
        T : int
        u : array_like, shape (..., T, p), optional

        Returns
        -------
        c : ndarray, shape (..., T-1, n)
            Transition offsets.
        e : ndarray, shape (..., T, m)
            Observation offsets.
        """
        u = check_inputs(self, u, T)
        batch = () if u is None else u.shape[:-2]
        c = np.zeros(batch + (T - 1, self.n))
        e = np.zeros(batch + (T, self.m))
        if self.b is not None:
            c = c + (self.b if "b" in self.per_step else self.b[None])[: T - 1]
        if self.d is not None:
            e = e + (self.d if "d" in self.per_step else self.d[None])
        if u is not None:
            if self.B is not None:
                Bs = self.B if "B" in self.per_step else self.B[None]
                c = c + np.einsum(
                    "...tij,...tj->...ti",
                    np.broadcast_to(Bs, (T - 1,) + self.B.shape[-2:]),
                    u[..., : T - 1, :],
                )
            if self.D is not None:
                Ds = self.D if "D" in self.per_step else self.D[None]
                e = e + np.einsum("...tij,...tj->...ti", np.broadcast_to(Ds, (T,) + self.D.shape[-2:]), u)
        return c, e

    def stacked(self, name: str, T: int) -> np.ndarray:
        """Parameter ``name`` with its time axis (constants repeated)."""
        v = getattr(self, name)
        if v is None:
            raise ParameterError(f"the model has no parameter {name}")
        if name in self.per_step:
            return v
        steps = T - 1 if _SPEC[name][1] == "trans" else T
        return np.broadcast_to(v, (steps,) + v.shape)


def check_observations(model: LGSSM, y) -> np.ndarray:
    """Observations as an array of shape ``(..., T, m)``.

    NaN marks missing values.

    A one-dimensional ``y`` is read as ``(T, 1)`` when ``m = 1``.

    Raises
    ------
    DimensionError
        When the last axis is not ``m`` or there are no time steps.
    ParameterError
        For inf, complex or non-numeric values.
    """
    y = real_array(y, "observations y", allow_nan=True)
    if y.ndim == 1 and model.m == 1:
        y = y[:, None]
    if y.ndim < 2:
        raise DimensionError(f"observations y: expected shape (..., T, m) with m={model.m}, got {y.shape}")
    if y.shape[-1] != model.m:
        raise DimensionError(f"observations y: expected {model.m} columns (m from C), got shape {y.shape}")
    model.check_horizon(y.shape[-2])
    return y


def check_inputs(model: LGSSM, u, T: int) -> np.ndarray | None:
    """Inputs as an array of shape ``(..., T, p)``, or None.

    None when the model takes no inputs.

    ``u`` may have ``T - 1`` rows when the model has no ``D``.
    """
    if u is None:
        if model.p:
            raise ParameterError(f"the model has input matrices (p={model.p}) but no inputs u were given")
        return None
    if not model.p:
        raise ParameterError("inputs u were given but the model has no input matrices B or D")
    u = real_array(u, "inputs u")
    if u.ndim < 2 or u.shape[-1] != model.p:
        raise DimensionError(f"inputs u: expected shape (..., T, p) with p={model.p}, got {u.shape}")
    if u.shape[-2] == T - 1 and model.D is None:
        u = np.concatenate([u, np.zeros(u.shape[:-2] + (1, model.p))], axis=-2)
    if u.shape[-2] != T:
        raise DimensionError(f"inputs u: expected T={T} rows (T-1={T - 1} without D), got {u.shape[-2]}")
    return u


def psd_sqrt(V: np.ndarray) -> np.ndarray:
    """A square root ``L L' = V`` of PSD matrices (singular ok)."""
    w, U = np.linalg.eigh(V)
    return U * np.sqrt(np.clip(w, 0.0, None))[..., None, :]


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated trajectory of a state-space model.

    Attributes
    ----------
    x : ndarray, shape (T, n)
        States.
    y : ndarray, shape (T, m)
        Observations.
    u : ndarray, shape (T, p), or None
        The inputs used.
    """

    x: np.ndarray
    y: np.ndarray
    u: np.ndarray | None = None


def simulate(model: LGSSM, T: int, u=None, seed=None) -> Simulation:
    """Draw a state trajectory and observations from the model.

    Parameters
    ----------
    model : LGSSM
    T : int
        Horizon (at least 1).
    u : array_like, shape (T, p), optional
        Known inputs (required when the model has ``B`` or ``D``).
    seed : int or numpy.random.Generator, optional

    Returns
    -------
    Simulation

    Examples
    --------
    >>> from kalman import LGSSM, simulate
    >>> sim = simulate(LGSSM(A=0.9, C=1.0, Q=1.0, R=0.5, m0=[0.0], P0=1.0), 3, seed=1)
    >>> sim.y.shape
    (3, 1)
    """
    if not isinstance(model, LGSSM):
        raise ParameterError(f"simulate takes an LGSSM model first, got {type(model).__name__}")
    T = model.check_horizon(T)
    u = check_inputs(model, u, T)
    if u is not None and u.ndim != 2:
        raise DimensionError(f"simulate takes inputs of shape (T, p), got {u.shape}")
    rng = rng_from(seed)
    c, e = model.offsets(T, u)
    n, m = model.n, model.m
    x = np.zeros((T, n))
    y = np.zeros((T, m))
    x[0] = model.m0 + psd_sqrt(model.P0) @ rng.standard_normal(n)
    for t in range(T):
        if t > 0:
            Q = model.param("Q", t - 1)
            x[t] = model.param("A", t - 1) @ x[t - 1] + c[t - 1] + psd_sqrt(Q) @ rng.standard_normal(n)
        R = model.param("R", t)
        y[t] = model.param("C", t) @ x[t] + e[t] + psd_sqrt(R) @ rng.standard_normal(m)
    return Simulation(x=x, y=y, u=u)
