"""Unit-variance stationary kernels of time lag, with their derivative in the lengthscale.

Names: "se" (squared exponential), "matern12", "matern32", "matern52" (closed forms) and "matern:<nu>" for any
0 < nu <= 60 through the modified Bessel function of the second kind (e.g. the paper's "matern:2").
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np
from scipy.special import gammaln, kve

from robocell.lfd.errors import InputError

CLOSED_FORM_NU = {"matern12": 0.5, "matern32": 1.5, "matern52": 2.5}
KERNEL_NAMES = ("se", *CLOSED_FORM_NU)
# K_nu(x) overflows double precision near x = 0 beyond this order; such kernels are "se" to 1e-2 anyway.
MAX_BESSEL_NU = 60.0


@lru_cache(maxsize=64)
def parse_kernel(name: str) -> tuple[str, float]:
    """Split a kernel name into (family, nu); family is "se" or "matern" (nu = inf for "se")."""
    if name == "se":
        return "se", np.inf
    if name in CLOSED_FORM_NU:
        return "matern", CLOSED_FORM_NU[name]
    if isinstance(name, str) and name.startswith("matern:"):
        try:
            nu = float(name.split(":", 1)[1])
        except ValueError:
            nu = float("nan")
        if np.isfinite(nu) and 0 < nu <= MAX_BESSEL_NU:
            return "matern", nu
    raise InputError(
        f"unknown kernel {name!r}; use one of {', '.join(KERNEL_NAMES)} or 'matern:<nu>' with "
        f"0 < nu <= {MAX_BESSEL_NU:g} (larger nu: use 'se')",
        field="kernels",
        value=name,
    )


def kernel_and_derivative(name: str, lag: np.ndarray, lengthscale: float) -> tuple[np.ndarray, np.ndarray]:
    """Kernel value kappa(r) and d kappa / d lengthscale at lags ``r = |t - t'|`` (any shape, seconds).

    Returns
    -------
    value, derivative : arrays of the shape of ``lag``; value is 1 at r = 0; derivative in 1/seconds.
    """
    family, nu = parse_kernel(name)
    r = np.abs(np.asarray(lag, dtype=float))
    ell = float(lengthscale)
    if family == "se":
        value = np.exp(-0.5 * (r / ell) ** 2)
        return value, value * r**2 / ell**3
    x = np.sqrt(2.0 * nu) * r / ell
    if nu == 0.5:
        value = np.exp(-x)
        return value, value * x / ell
    if nu == 1.5:
        e = np.exp(-x)
        return (1.0 + x) * e, e * x**2 / ell
    if nu == 2.5:
        e = np.exp(-x)
        return (1.0 + x + x**2 / 3.0) * e, e * x**2 * (1.0 + x) / (3.0 * ell)
    return matern_bessel(nu, r, ell)


def matern_bessel(nu: float, lag: np.ndarray, lengthscale: float) -> tuple[np.ndarray, np.ndarray]:
    """Matern kernel of any smoothness ``nu`` through the Bessel function, with d/d lengthscale.

    k = c x^nu K_nu(x), x = sqrt(2 nu) r / l, c = 2^(1-nu) / Gamma(nu); evaluated in log space (exponentially
    scaled K) so that large nu and large lags neither overflow nor produce 0 * inf.
    d/dx [x^nu K_nu(x)] = -x^nu K_{nu-1}(x) gives dk/dl = c x^(nu+1) K_{nu-1}(x) / l.
    """
    r = np.abs(np.asarray(lag, dtype=float))
    ell = float(lengthscale)
    x = np.sqrt(2.0 * nu) * r / ell
    safe = np.where(x > 0, x, 1.0)
    log_c = (1.0 - nu) * np.log(2.0) - gammaln(nu)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        log_xk = np.log(safe) * nu + np.log(kve(nu, safe)) - safe
        log_dk = np.log(safe) * (nu + 1.0) + np.log(kve(nu - 1.0, safe)) - safe
    value = np.where(x > 0, np.exp(log_c + log_xk), 1.0)
    derivative = np.where(x > 0, np.exp(log_c + log_dk) / ell, 0.0)
    # K_nu overflows where x is tiny (below 1e-31 for nu = 10, 3e-5 for nu = 60): there the series about 0,
    # k = 1 - x^2 / (4 (nu - 1)) + O(x^4) and dk/dl = x^2 / (2 (nu - 1) l), is exact to rounding (nu > 1; a
    # smaller order does not overflow at any representable x > 0).
    lost = ~np.isfinite(value) | ~np.isfinite(derivative)
    if np.any(lost):
        x2 = x[lost] ** 2
        value[lost] = 1.0 - x2 / (4.0 * (nu - 1.0)) if nu > 1 else 1.0
        derivative[lost] = x2 / (2.0 * (nu - 1.0) * ell) if nu > 1 else 0.0
    return value, derivative


def _se(x: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * x * x)


def _matern12(x: np.ndarray) -> np.ndarray:
    return np.exp(-x)


def _matern32(x: np.ndarray) -> np.ndarray:
    return (1.0 + x) * np.exp(-x)


def _matern52(x: np.ndarray) -> np.ndarray:
    return (1.0 + x + x * x / 3.0) * np.exp(-x)


_CLOSED_FORMS = {0.5: _matern12, 1.5: _matern32, 2.5: _matern52}


def closed_form(name: str) -> tuple[float, Callable[[np.ndarray], np.ndarray]] | None:
    """(c, f) with kappa(r) = f(c r / l) for a kernel with a closed form (c = sqrt(2 nu) for Matern, 1 for "se"),
    None for the Bessel-function Materns. Lets a caller scale the lags once per lengthscale and call f alone."""
    family, nu = parse_kernel(name)
    if family == "se":
        return 1.0, _se
    form = _CLOSED_FORMS.get(nu)
    return None if form is None else (float(np.sqrt(2.0 * nu)), form)


def kernel(name: str, lag: np.ndarray, lengthscale: float) -> np.ndarray:
    """Kernel value only; see :func:`kernel_and_derivative`."""
    r = np.abs(np.asarray(lag, dtype=float))
    form = closed_form(name)
    if form is None:
        return matern_bessel(parse_kernel(name)[1], r, lengthscale)[0]
    scale, f = form
    return f(scale * r / lengthscale)
