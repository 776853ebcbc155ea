"""Gaussian messages in three parametrisations, with explicit, lazy conversions.

A message is a non-negative function (or measure) ``mu(x) = exp(log_scale) * g(x)`` on an edge of dimension
``n``, possibly with leading batch dimensions. Its *form* is the parametrisation it was computed in:

``"moments"``
    ``g = N(mean, cov)``, a normalised Gaussian measure. ``cov`` may be singular; ``cov = 0`` is a point
    mass (a clamped value).
``"canonical"``
    ``g(x) = exp(-x' precision x / 2 + xi' x)``. ``precision`` may be singular; ``precision = 0`` is the
    vague (uniform) message.
``"dual"``
    The dual pair of Loeliger et al. (2007, Tables 5-6) for a *backward* message on an edge whose forward
    message ``ref`` is known: ``W_tilde = (V_fwd + V_bwd)^-1`` and ``xi_tilde = W_tilde (m_fwd - m_bwd)``.
    The vague backward message is exactly ``W_tilde = 0, xi_tilde = 0``. Dual messages carry no scale.

Conversions (:meth:`Gaussian.to`) solve linear systems and never invert a singular matrix: converting a
point mass to canonical form, or a vague message to moments, raises :class:`~fgraph.exceptions.NumericalError`.
The scale is carried through conversions exactly, so that products of messages give the log evidence.

Examples
--------
>>> import numpy as np
>>> from fgraph import Gaussian
>>> m = Gaussian.moments([1.0, 2.0], np.diag([2.0, 4.0]))
>>> m.precision
array([[0.5 , 0.  ],
       [0.  , 0.25]])
>>> Gaussian.vague(2).form, Gaussian.point([3.0]).cov
('canonical', array([[0.]]))
"""

from __future__ import annotations

import numpy as np

from fgraph import linalg as la
from fgraph.validate import check_psd, check_vector, sum_is_finite
from fgraph.exceptions import DimensionError, NumericalError, ParameterError

__all__ = ["Gaussian", "FORMS"]

#: The parametrisations a message can be in.
FORMS = ("moments", "canonical", "dual")


class Gaussian:
    """A (possibly degenerate, possibly batched) Gaussian message.

    Build messages with :meth:`moments`, :meth:`canonical`, :meth:`dual`, :meth:`vague` or :meth:`point`;
    the constructor itself is internal. Messages are immutable: derived parameters are computed on first
    access and cached.

    Attributes
    ----------
    form : {"moments", "canonical", "dual"}
        The parametrisation the message was computed in.
    dim : int
        Dimension ``n`` of the edge.
    batch_shape : tuple of int
        Leading batch dimensions.
    log_scale : ndarray of shape batch_shape, or None
        Log of the scale factor; ``None`` when not tracked (dual messages).
    """

    __slots__ = ("form", "dim", "batch_shape", "log_scale", "_mean", "_cov", "_xi", "_prec", "_xt", "_Wt", "_ref",
                 "_finite", "_logdet")

    def __init__(self, form, a, b, log_scale=None, ref=None):
        if type(a) is not np.ndarray:  # (array_like parameters from outside the engine)
            a = np.asarray(a, dtype=float)
        if type(b) is not np.ndarray:
            b = np.asarray(b, dtype=float)
        self.form = form
        self._mean = self._cov = self._xi = self._prec = self._xt = self._Wt = None
        if form == "moments":
            self._mean, self._cov = a, b
        elif form == "canonical":
            self._xi, self._prec = a, b
        elif form == "dual":
            self._xt, self._Wt = a, b
        else:  # pragma: no cover - internal misuse
            raise ValueError(f"unknown form {form!r}")
        self._ref = ref
        self._finite = False  # True once is_finite has found it so (the parameters never change)
        self._logdet = None  # log |cov| or log |precision| of the native form, once a conversion factored it
        self.dim = a.shape[-1]
        self.batch_shape = a.shape[:-1] if a.shape[:-1] == b.shape[:-2] else np.broadcast_shapes(
            a.shape[:-1], b.shape[:-2])
        if log_scale is not None:
            log_scale = np.asarray(log_scale, dtype=float)
            if log_scale.shape != self.batch_shape:
                log_scale = np.broadcast_to(log_scale, self.batch_shape)
        self.log_scale = log_scale

    # ------------------------------------------------------------------ constructors
    @classmethod
    def moments(cls, mean, cov, log_scale=0.0, *, check: bool = True, what: str = "message") -> "Gaussian":
        """A message in moment form ``N(mean, cov)``.

        Parameters
        ----------
        mean : array_like, shape (..., n)
        cov : array_like, shape (..., n, n)
            Symmetric positive semidefinite; zero for a point mass.
        log_scale : float or array_like, shape (...)
        check : bool
            Validate shapes, finiteness, symmetry and semidefiniteness (user input); rules pass ``False``.
        what : str
            How to name the message in an error message.
        """
        if check:
            mean = check_vector(mean, f"mean of {what}")
            cov = check_psd(cov, f"cov of {what}", mean.shape[-1])
            _check_batch(mean, cov, what)
        else:
            mean = np.asarray(mean, dtype=float)
            cov = np.asarray(cov, dtype=float)
        return cls("moments", mean, cov, log_scale)

    @classmethod
    def canonical(cls, xi, precision, log_scale=0.0, *, check: bool = True, what: str = "message") -> "Gaussian":
        """A message in canonical form ``exp(-x' precision x / 2 + xi' x)``.

        Parameters
        ----------
        xi : array_like, shape (..., n)
            Precision-weighted mean.
        precision : array_like, shape (..., n, n)
            Symmetric positive semidefinite; zero for the vague message.
        log_scale : float or array_like, shape (...)
        check : bool
            Validate the parameters (user input); rules pass ``False``.
        what : str
            How to name the message in an error message.
        """
        if check:
            xi = check_vector(xi, f"xi of {what}")
            precision = check_psd(precision, f"precision of {what}", xi.shape[-1])
            _check_batch(xi, precision, what)
        else:
            xi = np.asarray(xi, dtype=float)
            precision = np.asarray(precision, dtype=float)
        return cls("canonical", xi, precision, log_scale)

    @classmethod
    def dual(cls, xi_tilde, W_tilde, ref: "Gaussian", *, check: bool = True) -> "Gaussian":
        """A backward message in the dual form ``(xi_tilde, W_tilde)`` relative to the forward message ``ref``.

        Parameters
        ----------
        xi_tilde : array_like, shape (..., n)
        W_tilde : array_like, shape (..., n, n)
        ref : Gaussian
            The forward message on the same edge.
        check : bool
            Validate the parameters (user input); rules pass ``False``.
        """
        if not isinstance(ref, Gaussian):
            raise ParameterError(f"a dual message needs the forward message on its edge as ref, got "
                                 f"{type(ref).__name__}")
        if check:
            xi_tilde = check_vector(xi_tilde, "xi_tilde of dual message")
            W_tilde = check_psd(W_tilde, "W_tilde of dual message", xi_tilde.shape[-1])
        else:
            xi_tilde = np.asarray(xi_tilde, dtype=float)
            W_tilde = np.asarray(W_tilde, dtype=float)
        if ref.dim != xi_tilde.shape[-1]:
            raise DimensionError(f"dual message of dimension {xi_tilde.shape[-1]} with a reference of {ref.dim}")
        return cls("dual", xi_tilde, W_tilde, None, ref)

    @classmethod
    def vague(cls, dim: int, batch_shape: tuple = ()) -> "Gaussian":
        """The vague (uniform, zero-precision) message of dimension ``dim``.

        Parameters
        ----------
        dim : int
        batch_shape : tuple of int
        """
        shape = tuple(batch_shape)
        return cls("canonical", np.zeros(shape + (dim,)), np.zeros(shape + (dim, dim)), np.zeros(shape))

    @classmethod
    def point(cls, value, *, what: str = "point mass") -> "Gaussian":
        """A point mass (zero covariance) at ``value`` of shape ``(..., n)``.

        Parameters
        ----------
        value : array_like, shape (..., n)
        what : str
            How to name the value in an error message.
        """
        value = check_vector(value, what)
        n = value.shape[-1]
        return cls("moments", value, np.zeros(value.shape + (n,)), np.zeros(value.shape[:-1]))

    # ------------------------------------------------------------------ parameters (lazy)
    @property
    def mean(self) -> np.ndarray:
        """Mean, shape ``(..., n)``; computing it from a singular precision raises NumericalError."""
        if self._mean is None:
            self._fill_moments()
        return self._mean

    @property
    def cov(self) -> np.ndarray:
        """Covariance, shape ``(..., n, n)``."""
        if self._cov is None:
            self._fill_moments()
        return self._cov

    @property
    def xi(self) -> np.ndarray:
        """Precision-weighted mean, shape ``(..., n)``; from a singular covariance raises NumericalError."""
        if self._xi is None:
            self._fill_canonical()
        return self._xi

    @property
    def precision(self) -> np.ndarray:
        """Precision, shape ``(..., n, n)``."""
        if self._prec is None:
            self._fill_canonical()
        return self._prec

    @property
    def xi_tilde(self) -> np.ndarray:
        """Dual ``xi_tilde`` (dual messages only)."""
        self._need_dual()
        return self._xt

    @property
    def W_tilde(self) -> np.ndarray:
        """Dual ``W_tilde`` (dual messages only)."""
        self._need_dual()
        return self._Wt

    @property
    def ref(self) -> "Gaussian | None":
        """The forward message a dual message is expressed against."""
        return self._ref

    def _need_dual(self):
        if self.form != "dual":
            raise ParameterError(
                f"the dual pair of a {self.form} message needs the forward message: use .to('dual', ref=...)"
            )

    def _fill_canonical(self):
        if self.form == "moments":
            self._logdet = la.logdet_pd(self._cov, "covariance (converting moments to canonical form)")
            self._prec, self._xi = _inverse_and_vector(self._cov, self._mean)
        else:  # dual -> canonical: W = (I - Wt V)^-1 Wt, xi = (I - Wt V)^-1 (Wt m - xt)
            ref = self._ref
            V, m = ref.cov, ref.mean
            S = np.eye(self.dim) - self._Wt @ V
            what = "matrix I - W_tilde V_fwd (the backward message has infinite precision somewhere)"
            if np.any(np.linalg.cond(S) > 1e10):
                raise NumericalError(f"cannot convert a dual message to canonical form: the {what} is singular")
            self._prec = la.sym(la.solve(S, self._Wt, what))
            self._xi = la.solve_vec(S, la.mv(self._Wt, m) - self._xt, what)

    def _fill_moments(self):
        if self.form == "dual" and self._prec is None:
            self._fill_canonical()
        logdet = la.logdet_pd(self._prec, "precision (converting canonical to moments form)")
        if self.form == "canonical":
            self._logdet = logdet
        self._cov, self._mean = _inverse_and_vector(self._prec, self._xi)

    # ------------------------------------------------------------------ conversions
    def to(self, form: str, ref: "Gaussian | None" = None) -> "Gaussian":
        """This message in another parametrisation, with the scale converted exactly.

        Parameters
        ----------
        form : {"moments", "canonical", "dual"}
        ref : Gaussian, optional
            The forward message on the same edge; needed to convert to ``"dual"``.

        Raises
        ------
        NumericalError
            When the conversion would invert a singular matrix (point mass to canonical, vague to moments).
        """
        if form == self.form and (form != "dual" or ref is None or ref is self._ref):
            return self
        if form == "dual":
            if ref is None:
                raise ParameterError("converting to the dual form needs the forward message (ref=...)")
            return _to_dual(self, ref)
        ls = self.log_scale
        n = self.dim
        if form == "canonical":
            xi, W = self.xi, self.precision
            if ls is not None and self.form == "moments":
                ls = ls - 0.5 * (n * la.LOG2PI + self._native_logdet("covariance") + la.dot(self._mean, xi))
            return Gaussian("canonical", xi, W, ls)
        if form == "moments":
            m, V = self.mean, self.cov
            if ls is not None and self.form == "canonical":
                ls = ls + 0.5 * (n * la.LOG2PI - self._native_logdet("precision") + la.dot(self._xi, m))
            return Gaussian("moments", m, V, ls)
        raise ParameterError(f"unknown form {form!r}; the forms are {FORMS}")

    # ------------------------------------------------------------------ helpers
    def _native_logdet(self, what: str) -> np.ndarray:
        """``log det`` of the native covariance or precision (definite), from the factor a conversion kept."""
        if self._logdet is None:
            self._logdet = la.logdet_pd(self._native()[1], what)
        return self._logdet

    def is_vague(self) -> bool:
        """True for the exactly vague message (canonical form, zero precision)."""
        return self.form == "canonical" and not np.any(self._prec) and not np.any(self._xi)

    def is_point_mass(self) -> bool:
        """True for a point mass (moment form, zero covariance)."""
        return self.form == "moments" and not np.any(self._cov)

    def reflect(self) -> "Gaussian":
        """The message of ``-x``: ``mu(-x)``. Used where a rule calls its sibling (subtraction)."""
        if self.form == "moments":
            return Gaussian("moments", -self._mean, self._cov, self.log_scale)
        if self.form == "canonical":
            return Gaussian("canonical", -self._xi, self._prec, self.log_scale)
        return Gaussian("dual", -self._xt, self._Wt, None, self._ref.reflect())

    def with_scale(self, log_scale) -> "Gaussian":
        """The same message with another scale."""
        a, b = self._native()
        return Gaussian(self.form, a, b, log_scale, self._ref)

    def _native(self):
        if self.form == "moments":
            return self._mean, self._cov
        if self.form == "canonical":
            return self._xi, self._prec
        return self._xt, self._Wt

    def native(self) -> tuple[np.ndarray, np.ndarray]:
        """The two parameter arrays of the native form: (mean, cov), (xi, precision) or (xi_tilde, W_tilde)."""
        return self._native()

    def is_finite(self) -> bool:
        """True when the native parameters and the scale are finite."""
        if self._finite:  # a node's own message is sent in every run of a schedule: checked once
            return True
        a, b = self._native()
        parts = (a, b) if self.log_scale is None else (a, b, np.asarray(self.log_scale))
        if sum_is_finite(*parts):
            self._finite = True
            return True
        return all(bool(np.isfinite(x).all()) for x in parts)

    def sample(self, rng: np.random.Generator, size: tuple = ()) -> np.ndarray:
        """Draw samples of shape ``size + batch_shape + (n,)`` (moment form needed; PSD cov allowed)."""
        m, V = self.mean, self.cov
        w, U = np.linalg.eigh(V)
        # eigenvalues at round-off of the largest are the null space of a singular covariance: no spread there
        cut = V.shape[-1] * np.finfo(float).eps * np.abs(w).max(axis=-1, keepdims=True) if w.size else w
        root = U * np.sqrt(np.where(w > cut, w, 0.0))[..., None, :]
        z = rng.standard_normal(tuple(size) + m.shape)
        return m + la.mv(root, z)

    def __getitem__(self, index) -> "Gaussian":
        """Select batch elements: ``msg[3]`` or ``msg[:, 0]`` index the batch dimensions only."""
        if not isinstance(index, tuple):
            index = (index,)
        a, b = self._native()
        bs = self.batch_shape
        a = _take(a, bs, 1, index)
        b = _take(b, bs, 2, index)
        ls = None if self.log_scale is None else _take(np.asarray(self.log_scale), bs, 0, index)
        ref = None
        if self._ref is not None:  # the forward message may be batched more or less than the dual pair
            r = self._ref
            ra, rb = r.native()
            rs = np.broadcast_shapes(r.batch_shape, bs)
            r = Gaussian(r.form, np.broadcast_to(ra, rs + ra.shape[-1:]), np.broadcast_to(rb, rs + rb.shape[-2:]),
                         None if r.log_scale is None else np.broadcast_to(r.log_scale, rs))
            ref = r[index]
        return Gaussian(self.form, a, b, ls, ref)

    def __repr__(self) -> str:
        batch = f", batch_shape={self.batch_shape}" if self.batch_shape else ""
        if self.form == "moments":
            body = f"mean={_short(self._mean)}, cov={_short(self._cov)}"
        elif self.form == "canonical":
            body = f"xi={_short(self._xi)}, precision={_short(self._prec)}"
        else:
            body = f"xi_tilde={_short(self._xt)}, W_tilde={_short(self._Wt)}"
        return f"Gaussian.{self.form}({body}{batch})"

    def _repr_html_(self) -> str:
        """Notebook display: form, dimension, batch shape and parameters as a table."""
        from fgraph.messages.html import gaussian_html

        return gaussian_html(self)


def _check_batch(vec, mat, what):
    try:
        np.broadcast_shapes(vec.shape[:-1], mat.shape[:-2])
    except ValueError:
        raise DimensionError(
            f"{what}: the batch shapes of the vector {vec.shape[:-1]} and of the matrix {mat.shape[:-2]} "
            f"do not broadcast"
        ) from None


def _short(a: np.ndarray) -> str:
    return np.array2string(np.asarray(a), precision=4, suppress_small=True, threshold=12).replace("\n", "")


def _to_dual(msg: Gaussian, ref: Gaussian) -> Gaussian:
    """Dual pair of backward message ``msg`` against forward ``ref`` (Loeliger et al. 2007, eqs. II.10-II.11).

    From canonical form: ``W_t = (I + W V)^-1 W`` and ``xi_t = (I + W V)^-1 (W m - xi)``, defined for any
    PSD ``W`` and ``V``. From moments form: ``W_t = (V + V_b)^-1``, ``xi_t = W_t (m - m_b)``.
    """
    if msg.form == "dual":
        return _rebase_dual(msg, ref)
    if ref.dim != msg.dim:
        raise DimensionError(f"dual conversion: message of dimension {msg.dim}, reference of {ref.dim}")
    V, m = ref.cov, ref.mean
    if msg.form == "canonical":
        W, xi = msg._prec, msg._xi
        S = np.eye(msg.dim) + W @ V
        Wt = la.sym(la.solve(S, W, "matrix I + W V"))
        xt = la.solve_vec(S, la.mv(W, m) - xi, "matrix I + W V")
        return Gaussian("dual", xt, Wt, None, ref)
    Ssum = V + msg._cov
    la.chol(Ssum, "sum of the forward and backward covariances (dual conversion)")
    Wt = la.sym(la.solve(Ssum, np.broadcast_to(np.eye(msg.dim), Ssum.shape), "sum of covariances"))
    xt = la.mv(Wt, m - msg._mean)
    return Gaussian("dual", xt, Wt, None, ref)


def _rebase_dual(msg: Gaussian, ref: Gaussian) -> Gaussian:
    """The dual pair of the same backward message against another forward message ``ref``.

    With ``dV = V_ref' - V_ref`` and ``dm = m_ref' - m_ref``: ``W_t' = (I + W_t dV)^-1 W_t`` and
    ``xi_t' = (I + W_t dV)^-1 (W_t dm + xi_t)``; needs only ``V_ref' + V_bwd`` to be invertible, so a backward
    message with infinite precision in some direction is handled exactly.
    """
    old = msg._ref
    if old is ref:
        return msg
    dV = ref.cov - old.cov
    dm = ref.mean - old.mean
    S = np.eye(msg.dim) + msg._Wt @ dV
    what = "matrix I + W_tilde (V_new - V_old) (rebasing a dual message)"
    Wt = la.sym(la.solve(S, msg._Wt, what))
    xt = la.solve_vec(S, la.mv(msg._Wt, dm) + msg._xt, what)
    return Gaussian("dual", xt, Wt, None, ref)


def _take(x: np.ndarray, bs: tuple, core: int, index: tuple) -> np.ndarray:
    """``broadcast_to(x, bs + core shape)[index]`` without broadcasting ``x`` first where it can be helped.

    A parameter that is the same along a batch axis (length 1 there, e.g. the shared covariance of a batch
    of data sequences) stays length 1 under integer and slice indices, so that later rules do not repeat
    its work once per batch element.
    """
    cs = x.shape[x.ndim - core:] if core else ()
    if len(index) > len(bs) or not all(isinstance(i, (int, np.integer, slice)) for i in index):
        return np.broadcast_to(x, bs + cs)[index]
    own = x.reshape((1,) * (len(bs) + core - x.ndim) + x.shape)
    sel = []
    for k, i in enumerate(index):
        if own.shape[k] == 1 and bs[k] != 1:
            if isinstance(i, slice):
                n = len(range(*i.indices(bs[k])))
                if n == 0:
                    return np.broadcast_to(x, bs + cs)[index]
                sel.append(slice(None))
            else:
                if not -bs[k] <= i < bs[k]:
                    raise IndexError(f"index {i} is out of bounds for a batch axis of length {bs[k]}")
                sel.append(0)
        else:
            sel.append(i)
    return own[tuple(sel)]


def _inverse_and_vector(M: np.ndarray, v: np.ndarray) -> tuple:
    """``(M^-1, M^-1 v)`` for definite ``M (..., n, n)`` (symmetrised): one solve for both, or, where ``v``
    carries batch axes ``M`` lacks (a batch of data through one model), ``M^-1 v`` as the product with the
    inverse just formed (the conversion's definition, ``xi = W m`` or ``m = V xi``): LAPACK's solve with a
    small matrix and a million right-hand sides is ten times slower than that product."""
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    if v.shape[:-1] == np.broadcast_shapes(M.shape[:-2], v.shape[:-1]) and v.shape[:-1] != M.shape[:-2] \
            and v.size > 64 * M.size:
        Minv = la.sym(la.solve(M, eye))
        return Minv, la.mv(Minv, v)
    X, y = la.solve_pair(M, eye, v)
    return la.sym(X), y
