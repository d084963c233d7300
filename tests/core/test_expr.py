import numpy as np
import pytest

from pbetc_core.expr import ExpressionError, compile_expression, profile_on_grid


def test_expression_evaluates_like_numpy():
    x = np.linspace(0, 1, 11)
    f = compile_expression("1.5 + 0.5*sin(pi*x) - x**2/3")
    np.testing.assert_allclose(f(x), 1.5 + 0.5 * np.sin(np.pi * x) - x**2 / 3)


@pytest.mark.parametrize("text", [
    "__import__('os').system('true')", "x.real", "open('f')", "(lambda: 1)()", "[1, 2]", "y + 1",
    "sin(x, out=x)", "'a'", "x if x else 1", "",
])
def test_disallowed_expressions_are_rejected(text):
    with pytest.raises(ExpressionError):
        compile_expression(text)(np.zeros(3))


def test_profile_from_samples_must_match_grid():
    x = np.linspace(0, 1, 5)
    np.testing.assert_allclose(profile_on_grid([1, 2, 3, 4, 5], x, "u0"), [1, 2, 3, 4, 5])
    with pytest.raises(ExpressionError, match="one value per grid node"):
        profile_on_grid([1, 2, 3], x, "u0")
    with pytest.raises(ExpressionError, match="cannot be evaluated"):
        profile_on_grid("log(x)", x, "plant.lambda")
