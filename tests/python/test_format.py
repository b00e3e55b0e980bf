"""Values with their uncertainty: two significant digits of the error."""

import math

import pytest

from granstep._format import decimals_for, value_pm


@pytest.mark.parametrize(
    ("value", "err", "text"),
    [
        (2.7213, 0.8431, "2.72 ± 0.84"),
        (1.529, 0.0123, "1.529 ± 0.012"),
        # An unconstrained fit shows no digits it has not got.
        (95.39, 752.33, "95 ± 752"),
        # Rounding the error up to a new digit takes one decimal off.
        (3.0, 0.0996, "3.00 ± 0.10"),
        (3.0, 0.996, "3.0 ± 1.0"),
        (-0.004213, 0.00031, "-0.00421 ± 0.00031"),
    ],
)
def test_value_pm_rounds_to_the_errors_two_significant_digits(value, err, text):
    assert value_pm(value, err) == text


@pytest.mark.parametrize("err", [None, 0.0, math.nan, math.inf, -1.0])
def test_value_pm_without_a_usable_error_prints_the_value(err):
    assert value_pm(11.93, err) == "11.93"


@pytest.mark.parametrize("value", [None, math.nan, math.inf])
def test_value_pm_without_a_finite_value_prints_a_dash(value):
    assert value_pm(value, 0.1) == "–"


def test_decimals_for_refuses_what_has_no_digits():
    with pytest.raises(ValueError, match="err"):
        decimals_for(0.0)
    assert decimals_for(752.33) == 0
    assert decimals_for(0.84) == 2


@pytest.mark.parametrize(
    ("value", "err", "text"),
    [
        # Small against its error: two digits of the value, not "0.0 ± 2.8".
        (0.0123, 2.8, "0.012 ± 2.8"),
        (-0.0042, 2.8, "-0.0042 ± 2.8"),
        (0.35, 2.8, "0.35 ± 2.8"),
        (5.3, 75.0, "5.3 ± 75"),
        # The value's rounding carries too.
        (0.0996, 2.8, "0.10 ± 2.8"),
        # Two digits already at the error's decimals: as before.
        (13.0, 2140.0, "13 ± 2140"),
        # Zero is zero, without a sign.
        (0.0, 2.8, "0.0 ± 2.8"),
        (-0.0, 2.8, "0.0 ± 2.8"),
    ],
)
def test_value_pm_keeps_two_significant_digits_of_the_value(value, err, text):
    assert value_pm(value, err) == text
