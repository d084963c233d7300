import numpy as np
import pytest
from scipy.special import iv, jv

from pbetc_core import Plant
from pbetc_core.kernels import (
    _goursat,
    bessel_kernel,
    bessel_ratio,
    closed_form_kernels,
    inversion_residual,
    numerical_kernels,
)


def test_bessel_ratio_matches_scipy_its_series_and_its_derivatives():
    s = np.array([1e-6, 5e-3, 0.3, 2.5, 40.0, -0.3, -2.5, -40.0])
    z = np.sqrt(np.abs(s))
    for m in range(3):
        ref = np.where(s > 0, iv(m + 1, z), jv(m + 1, z)) / (2**m * z ** (m + 1))
        np.testing.assert_allclose(bessel_ratio(s, m), ref, rtol=1e-12)
    # each order is the s-derivative of the one before, on both branches and across the series switch
    grid = np.array([-3.0, -0.5, -0.011, -0.009, 0.009, 0.011, 0.5, 3.0])
    h = 1e-6
    for m in range(2):
        fd = (bessel_ratio(grid + h, m) - bessel_ratio(grid - h, m)) / (2 * h)
        np.testing.assert_allclose(bessel_ratio(grid, m + 1), fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("theta1", [1, 0])
@pytest.mark.parametrize("inverse", [False, True])
def test_closed_form_satisfies_kernel_pde_and_boundary_conditions(theta1, inverse):
    lb, h = 2.5, 1e-3
    X, Y = np.meshgrid(np.linspace(0.2, 0.95, 16), np.linspace(0.05, 0.9, 16), indexing="ij")
    keep = Y < X - 3 * h
    X, Y = X[keep], Y[keep]

    def f(x, y):
        return bessel_kernel(lb, theta1, x, y, inverse)

    lap = (f(X + h, Y) - 2 * f(X, Y) + f(X - h, Y) - f(X, Y + h) + 2 * f(X, Y) - f(X, Y - h)) / h**2
    sign = -1 if inverse else 1  # (ctckeg): L_xx - L_yy = -lambda/eps L
    np.testing.assert_allclose(lap, sign * lb * f(X, Y), atol=1e-5)
    x = np.linspace(0, 1, 21)
    np.testing.assert_allclose(f(x, x), -lb * x / 2, atol=1e-14)  # (aamlper), (kkllspip)
    if theta1:
        dy = (f(x, np.full_like(x, h)) - f(x, np.full_like(x, -h))) / (2 * h)  # K even in y
        np.testing.assert_allclose(dy, 0, atol=1e-12)
    else:
        np.testing.assert_allclose(f(x, np.zeros_like(x)), 0, atol=1e-15)


@pytest.mark.parametrize("theta1", [1, 0])
def test_numerical_kernels_match_closed_form(theta1):
    plant = Plant.from_spec(0.1, "0.25", 2.0, theta1, 1 - theta1, 201)
    exact, approx = closed_form_kernels(plant), numerical_kernels(plant)
    errors = {name: float(np.abs(getattr(exact, name) - getattr(approx, name)).max()
                          / np.abs(getattr(exact, name)).max()) for name in ("K", "L", "k", "dk", "d2k")}
    print("relative max error numerical vs closed form:", errors)
    assert errors["K"] < 1e-6 and errors["L"] < 1e-6
    assert errors["k"] < 1e-5 and errors["dk"] < 1e-5 and errors["d2k"] < 1e-5


def test_numerical_kernels_converge_at_second_order():
    plant = Plant.from_spec(0.1, "0.25", 2.0, 1, 0, 201)
    exact = closed_form_kernels(plant)
    e1, e2 = (np.abs(numerical_kernels(plant, refine=r).K - exact.K).max() for r in (1, 2))
    assert 3.5 < e1 / e2 < 4.5


@pytest.mark.parametrize("theta1", [1, 0])
@pytest.mark.parametrize("lam", ["0.25", "0.5 + 0.25*sin(pi*x)", "0.2 + 0.6*x**2"])
def test_transforms_invert_each_other(theta1, lam):
    plant = Plant.from_spec(0.2, lam, 2.5, theta1, 1 - theta1, 201)
    kern = closed_form_kernels(plant) if lam == "0.25" else numerical_kernels(plant)
    residual = inversion_residual(plant, kern.K, kern.L)
    print(f"inversion residual ({kern.method}, theta1={theta1}, lambda={lam}): {residual:.2e}")
    assert residual < 5e-5 * np.abs(kern.K).max()


def test_printed_inverse_kernel_equation_does_not_invert_for_varying_lambda():
    """(ctckeg) with lambda(y), as printed, fails the inversion identity; lambda(x) passes."""
    plant = Plant.from_spec(0.2, "0.5 + 0.25*sin(pi*x)", 2.5, 1, 0, 201)
    kern = numerical_kernels(plant)
    printed, _ = _goursat(plant, lambda xc, yc: -np.interp(yc, plant.grid.x, plant.lam) / plant.eps, 2)
    good = inversion_residual(plant, kern.K, kern.L)
    bad = inversion_residual(plant, kern.K, np.tril(printed))
    assert bad > 100 * good


def test_unknown_kernel_method_is_an_error_not_a_silent_fallback():
    from pbetc_core import ParameterError, kernels_for

    plant = Plant.from_spec(0.1, "0.25", 2.0, 1, 0, 201)
    with pytest.raises(ParameterError, match="unknown kernel method 'bessel'"):
        kernels_for(plant, "bessel")
    assert kernels_for(plant, "numerical").method == "numerical"
