"""Gaussian approximations of a nonlinear map ``y = f(x)``, ``x ~ N(m, P)``.

Every approximation here gives the same three things, batched over leading axes of ``m (..., n)`` and
``P (..., n, n)``: the *statistical linear regression* of ``f`` about ``N(m, P)``, an affine map with noise

    f(x) ~ A x + b + e,    e ~ N(0, Omega),

and through it the Gaussian of ``y``: ``N(A m + b, A P A' + Omega)``. A nonlinear node (:class:`fgraph.Nonlinear`)
that holds such a linearisation is an exact linear-Gaussian factor, so every linear rule applies to it.

:class:`Linearization`
    The first-order expansion about the mean: ``A = df/dx(m)``, ``b = f(m) - A m``, ``Omega = 0`` (the
    extended Kalman filter's approximation).
:class:`Unscented`, :class:`Cubature`, :class:`GaussHermite`
    Sigma-point rules: points ``m + L xi_i`` (``L L' = P``) with mean weights ``wm`` and covariance weights
    ``wc``; with ``Y_i = f(m + L xi_i)``, ``y_bar = sum wm_i Y_i``, ``S = sum wc_i (Y_i - y_bar)(Y_i - y_bar)'``,
    ``C = sum wc_i (X_i - m)(Y_i - y_bar)'``: ``A = C' P^-1``, ``b = y_bar - A m``, ``Omega = S - A P A'``
    (Arasaratnam & Haykin 2009; Sarkka 2013, Ch. 5 and 9; Garcia-Fernandez, Svensson & Sarkka 2017). ``f`` is
    called once on all points of all batch elements.

A singular ``P`` (a point mass, or a Gaussian on a subspace) is exact: the points span the range of ``P``,
``A`` along it comes from the regression, and along the null space of ``P`` from the Jacobian at the
mean (the limit of the regression as the spread there goes to zero); a point mass gives the linearisation.
A direction whose spread is below 1e-8 of the belief's scale counts as null: there the round-off of the
points and of ``f`` would enter the regression's slope at more than about 1e-8 of it.
With negative weights (an unscented transform with a small ``alpha``) ``Omega`` can come out indefinite;
that is refused with a :class:`~fgraph.exceptions.NumericalError` naming the weights, never passed on.

Examples
--------
>>> import numpy as np
>>> from fgraph.messages.approximations import Cubature, Linearization
>>> A, b, Om = Cubature().slr(np.sin, np.zeros(1), np.eye(1) * 1e-8)
>>> bool(np.allclose(A, 1.0)), bool(np.allclose(b, 0.0))
(True, True)
>>> A, b, Om = Linearization().slr(lambda x: x ** 2, np.array([3.0]), np.eye(1))
>>> float(A[0, 0]), float(b[0]), float(Om[0, 0])
(6.0, -9.0, 0.0)
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fgraph import linalg as la
from fgraph.exceptions import DimensionError, NumericalError, ParameterError
from fgraph.jacobians import METHODS, jacobian
from fgraph.validate import definite_factor

__all__ = ["Approximation", "Linearization", "SigmaPoints", "Unscented", "Cubature", "GaussHermite",
           "APPROXIMATIONS", "approximation"]

#: Relative size of a negative eigenvalue of ``Omega`` that is round-off (beyond it: refused).
_OMEGA_RTOL = 1e-9


def _jacobian_method(method: str) -> str:
    if method != "auto" and method not in METHODS:
        raise ParameterError(f"jacobian: unknown method {method!r}; expected 'auto' or one of {METHODS}")
    return method


def _evaluate(f: Callable, x: np.ndarray, m: int | None, what: str) -> np.ndarray:
    y = np.asarray(f(x))
    if y.ndim == x.ndim - 1 and m in (None, 1):
        y = y[..., None]
    if y.shape[:-1] != x.shape[:-1] or (m is not None and y.shape[-1] != m):
        want = x.shape[:-1] + ((m,) if m is not None else ("m",))
        raise DimensionError(f"{what}: f returned shape {y.shape} for points of shape {x.shape}, expected "
                             f"{want} (f must broadcast over leading axes; see vectorized=False)")
    if np.iscomplexobj(y) and not np.iscomplexobj(x):
        raise ParameterError(f"{what}: f returned complex values for real input")
    if not np.isfinite(y).all():
        raise NumericalError(f"{what}: f returned non-finite values")
    return y


def _jac(f, x, method, what):
    """Jacobian of batched ``f`` at ``x (..., n)``: ``"auto"`` is the complex step where ``f`` carries complex
    input through, else central differences."""
    if method == "auto":
        try:
            return jacobian(f, x, method="complex")
        except (ParameterError, TypeError, ValueError):
            return jacobian(f, x, method="fd")
    return jacobian(f, x, method=method)


class Approximation:
    """Base class: a rule that linearises ``f`` about a Gaussian (see the module docstring)."""

    #: Name in :data:`APPROXIMATIONS` and in schedules and drawings.
    name = "approximation"

    def slr(self, f: Callable, mean, cov, *, out_dim: int | None = None, what: str = "nonlinear node"):
        """The linearisation ``f(x) ~ A x + b + e``, ``e ~ N(0, Omega)``, about ``N(mean, cov)``.

        Parameters
        ----------
        f : callable
            ``f(x) -> (..., m)`` for ``x (..., n)``, broadcasting over leading axes.
        mean : array_like, shape (..., n)
        cov : array_like, shape (..., n, n)
            Positive semidefinite (zero: a point mass).
        out_dim : int, optional
            Expected ``m``.
        what : str
            Names the node in errors.

        Returns
        -------
        A : ndarray, shape (..., m, n)
        b : ndarray, shape (..., m)
        Omega : ndarray, shape (..., m, m)
        """
        raise NotImplementedError

    def __str__(self):
        return self.name


@dataclass(frozen=True)
class Linearization(Approximation):
    """First-order expansion about the mean (the extended Kalman filter's approximation).

    Parameters
    ----------
    jacobian : {"auto", "complex", "fd", "autograd"}
        How to differentiate (:mod:`fgraph.jacobians`); ``"auto"`` takes the complex step where ``f`` carries
        complex input through, else central differences.
    """

    jacobian: str = "auto"
    name = "linearization"

    def __post_init__(self):
        _jacobian_method(self.jacobian)

    def slr(self, f, mean, cov, *, out_dim=None, what="nonlinear node"):
        m = np.asarray(mean, float)
        y = _evaluate(f, m, out_dim, what)
        A = _jac(f, m, self.jacobian, what)
        b = y - la.mv(A, m)
        return A, b, np.zeros(A.shape[:-1] + A.shape[-2:-1])


class SigmaPoints(Approximation):
    """A sigma-point rule: unit points ``xi (k, n)`` and weights; subclasses give :meth:`unit`."""

    jacobian = "auto"

    def unit(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points and weights for ``N(0, I_n)`` (computed once per rule and dimension; read-only).

        Returns
        -------
        xi : ndarray, shape (k, n)
        wm, wc : ndarray, shape (k,)
            Mean and covariance weights (each sums to one but for the unscented ``wc``).
        """
        return _unit(self, n)

    def _unit(self, n: int) -> tuple:
        raise NotImplementedError

    def points(self, mean, cov) -> np.ndarray:
        """The sigma points ``m + L xi_i`` of ``N(mean, cov)``, shape ``(..., k, n)``."""
        m, P = np.asarray(mean, float), np.asarray(cov, float)
        xi, _, _ = self.unit(m.shape[-1])
        return m[..., None, :] + xi @ la.T(_sqrt(P))

    def slr(self, f, mean, cov, *, out_dim=None, what="nonlinear node"):
        m, P = np.asarray(mean, float), la.sym(np.asarray(cov, float))
        n = m.shape[-1]
        xi, wm, wc = self.unit(n)
        if not P.any():  # a point mass: the regression's limit is the linearisation, exactly
            return Linearization(self.jacobian).slr(f, m, P, out_dim=out_dim, what=what)
        ok = _resolved(np.linalg.eigvalsh(P), m).all(axis=-1)
        if ok.all():
            return self._slr_definite(f, m, P, xi, wm, wc, out_dim, what)
        if not ok.any():
            return self._slr_singular(f, m, P, xi, wm, wc, out_dim, what)
        # per element of the batch: the Cholesky points where every direction is resolved (the same points as
        # one element alone would get), the eigen-split elsewhere
        mb = np.broadcast_to(m, P.shape[:-1])
        full = self._slr_definite(f, mb[ok], P[ok], xi, wm, wc, out_dim, what)
        split = self._slr_singular(f, mb[~ok], P[~ok], xi, wm, wc, out_dim, what)
        out = []
        for a, b in zip(full, split):
            res = np.empty(ok.shape + a.shape[1:])
            res[ok], res[~ok] = a, b
            out.append(res)
        return tuple(out)

    def _slr_definite(self, f, m, P, xi, wm, wc, out_dim, what):
        L = definite_factor(P)
        if L is None:
            return self._slr_singular(f, m, P, xi, wm, wc, out_dim, what)
        ybar, dY, S, G = _point_moments(f, m, L, xi, wm, wc, out_dim, what)  # G (..., n, m): C = L G
        # A = C' P^-1 = G' L^-1; Omega = S - G' G, as the weighted Gram matrix of the regression's residuals
        # (the rules' points have sum wc xi xi' = I), which keeps it PSD where the weights are
        A = la.T(np.linalg.solve(la.T(L), G))
        Omega = self._psd(_residual_gram(dY, xi, G, wc), S, what, wm, wc)
        return A, ybar - la.mv(A, m), Omega

    def _slr_singular(self, f, m, P, xi, wm, wc, out_dim, what):
        """``P`` singular: the points span its range; ``A`` there by regression, on its null space the
        Jacobian at the mean."""
        w, U = np.linalg.eigh(P)
        pos = _resolved(w, m)
        root = np.where(pos, np.sqrt(np.where(pos, w, 0.0)), 0.0)
        ybar, dY, S, G = _point_moments(f, m, U * root[..., None, :], xi, wm, wc, out_dim, what)
        G = G * pos[..., :, None]  # eigen coordinates, range only
        inv_root = np.where(pos, 1.0 / np.where(pos, root, 1.0), 0.0)
        A_range = la.T(G * inv_root[..., :, None]) @ la.T(U)  # G' diag(1/root) U' on the range
        J = _jac(f, m, self.jacobian, what)
        null = U * (~pos)[..., None, :]
        A = A_range + J @ null @ la.T(U)
        Omega = self._psd(_residual_gram(dY, xi, G, wc), S, what, wm, wc)
        return A, ybar - la.mv(A, m), Omega

    def _psd(self, Om, S, what, wm, wc):
        Om = la.sym(Om)
        if not Om.size or wc.min() >= 0.0:
            # with non-negative weights Omega is the Schur complement of a weighted sample covariance: PSD
            return Om
        w, V = np.linalg.eigh(Om)
        scale = np.maximum(np.abs(np.diagonal(S, axis1=-2, axis2=-1)).max(axis=-1), 1e-300)
        if (w.min(axis=-1) < -_OMEGA_RTOL * scale).any():
            raise NumericalError(
                f"{what}: the {self} rule gives an indefinite noise covariance Omega (smallest eigenvalue "
                f"{w.min():.3g} against a scale of {scale.max():.3g}); its weights are negative (smallest mean weight "
                f"{wm.min():.3g}, covariance weight {wc.min():.3g} in {len(wm)} points): "
                f"use weights that are all positive (Unscented() with its defaults, Cubature(), GaussHermite())")
        if (w < 0).any():  # round-off: the projection onto the cone moves Omega by less than 1e-9 of its scale
            Om = la.sym((V * np.maximum(w, 0.0)[..., None, :]) @ la.T(V))
        return Om


@dataclass(frozen=True)
class Unscented(SigmaPoints):
    """The scaled unscented transform (Julier 2002; van der Merwe's parametrisation).

    ``2n + 1`` points ``m``, ``m +- sqrt(n + lambda) L e_i`` with ``lambda = alpha^2 (n + kappa) - n``; weights
    ``wm_0 = lambda / (n + lambda)``, ``wc_0 = wm_0 + 1 - alpha^2 + beta``, ``w_i = 1 / (2 (n + lambda))``.

    Parameters
    ----------
    alpha : float
        Spread; the default 1 keeps every weight non-negative (``alpha = 1e-3``, a common choice elsewhere,
        gives a centre weight near ``-10^6``).
    beta : float
        Prior knowledge of the distribution (2 is optimal for a Gaussian under the fourth-moment criterion,
        but makes ``wc_0`` differ from ``wm_0``).
    kappa : float, optional
        Secondary scaling; default ``max(3 - n, 0)`` (``n + kappa = 3`` matches the Gaussian's fourth
        moment where that keeps the weights positive).
    jacobian : {"auto", "complex", "fd", "autograd"}
        For directions in which the input has no spread (see the module docstring).
    """

    alpha: float = 1.0
    beta: float = 0.0
    kappa: float | None = None
    jacobian: str = "auto"
    name = "unscented"

    def __post_init__(self):
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ParameterError(f"Unscented: alpha must be positive and finite, got {self.alpha!r}")
        if not np.isfinite(self.beta):
            raise ParameterError(f"Unscented: beta must be finite, got {self.beta!r}")
        if self.kappa is not None and not np.isfinite(self.kappa):
            raise ParameterError(f"Unscented: kappa must be finite, got {self.kappa!r}")
        _jacobian_method(self.jacobian)

    def lam(self, n: int) -> float:
        """``lambda = alpha^2 (n + kappa) - n``."""
        kappa = max(3.0 - n, 0.0) if self.kappa is None else self.kappa
        return self.alpha**2 * (n + kappa) - n

    def _unit(self, n):
        lam = self.lam(n)
        if n + lam <= 0:
            raise ParameterError(f"Unscented: n + lambda = {n + lam:.3g} must be positive (alpha={self.alpha}, "
                                 f"kappa={self.kappa}, n={n})")
        c = np.sqrt(n + lam)
        xi = np.concatenate([np.zeros((1, n)), c * np.eye(n), -c * np.eye(n)])
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wm[0] = lam / (n + lam)
        wc = wm.copy()
        wc[0] += 1.0 - self.alpha**2 + self.beta
        return xi, wm, wc


@dataclass(frozen=True)
class Cubature(SigmaPoints):
    """The spherical-radial cubature rule: ``2n`` points ``m +- sqrt(n) L e_i``, weights ``1 / (2n)``
    (Arasaratnam & Haykin 2009); exact for polynomials of degree 3.

    Parameters
    ----------
    jacobian : {"auto", "complex", "fd", "autograd"}
        For directions in which the input has no spread.
    """

    jacobian: str = "auto"
    name = "cubature"

    def __post_init__(self):
        _jacobian_method(self.jacobian)

    def _unit(self, n):
        c = np.sqrt(n)
        xi = np.concatenate([c * np.eye(n), -c * np.eye(n)])
        w = np.full(2 * n, 0.5 / n)
        return xi, w, w


@dataclass(frozen=True)
class GaussHermite(SigmaPoints):
    """The Gauss-Hermite product rule: ``p^n`` points, exact for polynomials of degree ``2p - 1`` in each
    coordinate.

    Parameters
    ----------
    degree : int
        Points per dimension ``p`` (default 3).
    jacobian : {"auto", "complex", "fd", "autograd"}
        For directions in which the input has no spread.
    """

    degree: int = 3
    jacobian: str = "auto"
    name = "gauss-hermite"

    def __post_init__(self):
        if not isinstance(self.degree, (int, np.integer)) or isinstance(self.degree, bool) or self.degree < 1:
            raise ParameterError(f"GaussHermite: degree must be a positive integer, got {self.degree!r}")
        _jacobian_method(self.jacobian)

    def _unit(self, n):
        if self.degree**n > 1_000_000:
            raise ParameterError(f"GaussHermite: degree {self.degree} in {n} dimensions needs {self.degree}^{n} "
                                 f"points; use Cubature() or Unscented() in high dimensions")
        x1, w1 = np.polynomial.hermite_e.hermegauss(self.degree)
        w1 = w1 / w1.sum()
        xi = np.array(list(itertools.product(x1, repeat=n))).reshape(-1, n)
        w = np.prod(np.array(list(itertools.product(w1, repeat=n))).reshape(-1, n), axis=1)
        return xi, w, w

    def __str__(self):
        return f"gauss-hermite({self.degree})"


#: The approximations by name.
APPROXIMATIONS = {"linearization": Linearization, "unscented": Unscented, "cubature": Cubature,
                  "gauss-hermite": GaussHermite}


def approximation(spec) -> Approximation:
    """An approximation from an instance or its name (``"linearization"``, ``"unscented"``, ``"cubature"``,
    ``"gauss-hermite"``)."""
    if isinstance(spec, Approximation):
        return spec
    if isinstance(spec, str) and spec in APPROXIMATIONS:
        return APPROXIMATIONS[spec]()
    raise ParameterError(f"unknown approximation {spec!r}; expected an fgraph Approximation or one of "
                         f"{sorted(APPROXIMATIONS)}")


def _resolved(w: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Which eigen-directions of the covariance (eigenvalues ``w (..., n)``) the points resolve: along a
    spread ``s`` the points ``m + s xi`` and ``f`` on them carry round-off of about ``eps`` times the belief's
    scale (its largest spread or mean entry), which the regression divides by ``s``; below ``1e-8`` of the
    scale that would put more than ``eps / 1e-8 = 2e-8`` of error into its slope, and the regression's limit,
    the Jacobian, is used instead (its error is of the order of the spread squared). Above it the points
    resolve the direction, however far the mean is from the origin (a pendulum angle of 1,500 rad with a
    spread of 1e-3 is regressed, not linearised)."""
    scale = np.maximum(np.abs(w).max(axis=-1, keepdims=True), (m ** 2).max(axis=-1, keepdims=True))
    return w > 1e-16 * np.maximum(scale, 1e-300)


def _point_moments(f, m, L, xi, wm, wc, out_dim, what):
    """``f`` on the points ``m + L xi_k`` in one call: the weighted mean ``ybar (..., m)``, the deviations
    ``dY (..., k, m)``, their covariance ``S (..., m, m)`` and ``G = sum_k wc_k xi_k dY_k' (..., n, m)``."""
    Y = _evaluate(f, m[..., None, :] + xi @ la.T(L), out_dim, what)  # (..., k, m)
    ybar = wm @ Y
    dY = Y - ybar[..., None, :]
    return ybar, dY, la.T(dY * wc[:, None]) @ dY, la.T(xi * wc[:, None]) @ dY


def _residual_gram(dY, xi, G, wc):
    """``sum_k wc_k r_k r_k'`` with ``r_k = dY_k - G' xi_k``: ``S - G' G`` for point sets with
    ``sum_k wc_k xi_k xi_k' = I``."""
    r = dY - xi @ G
    return la.sym(la.T(r * wc[:, None]) @ r)


@functools.lru_cache(maxsize=256)
def _unit(rule: SigmaPoints, n: int) -> tuple:
    arrays = rule._unit(n)
    for a in arrays:
        a.setflags(write=False)
    return arrays


def _sqrt(P: np.ndarray) -> np.ndarray:
    """A square root ``L`` with ``L L' = P`` for PSD ``P``: Cholesky where definite, else from eigenvalues."""
    L = definite_factor(la.sym(P))
    if L is not None:
        return L
    w, U = np.linalg.eigh(la.sym(P))
    return U * np.sqrt(np.maximum(w, 0.0))[..., None, :]
