"""Numbers with their uncertainty, as papers print them.

``value_pm(2.7213, 0.8431)`` is ``"2.72 ± 0.84"``: the uncertainty to two
significant digits and the value to the same decimal place (never fewer
than the units: ``95.39 ± 752.33`` prints as ``"95 ± 752"``, which says the
fit did not constrain it, where ``"95.39 ± 752.33"`` claimed digits it has
not got). The value keeps at least two significant digits of its own: one
small against its error prints as ``"0.012 ± 2.8"``, not ``"0.0 ± 2.8"``,
which reads as a measured zero.
"""

from __future__ import annotations

import math

SIGNIFICANT = 2


def decimals_for(err: float) -> int:
    """Decimal places that show ``err`` to two significant digits (0 and up)."""
    if not math.isfinite(err) or err <= 0.0:
        raise ValueError(f"err must be finite and > 0, got {err!r}")
    return max(0, SIGNIFICANT - 1 - math.floor(math.log10(err)))


def value_pm(value: float | None, err: float | None, fallback: str = ".4g") -> str:
    """``value ± err`` rounded as above; the value alone (``fallback``) when
    ``err`` is missing, zero or not finite; "–" without a finite value."""
    if value is None or not math.isfinite(value):
        return "–"
    if err is None or not math.isfinite(err) or err <= 0.0:
        return format(value, fallback)
    # Rounding err may carry it to a new digit (0.0996 -> 0.100): count again.
    d = decimals_for(float(f"{err:.{decimals_for(err)}f}"))
    dv = d
    if value == 0.0:
        value = 0.0  # not "-0.0"
    else:
        # Two digits of the value too, with the same carry (0.0996 -> 0.10).
        dv = max(d, decimals_for(float(f"{abs(value):.{decimals_for(abs(value))}f}")))
    return f"{value:.{dv}f} ± {err:.{d}f}"
