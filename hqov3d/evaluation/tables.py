"""Numbers in markdown tables, the same way in every report and benchmark."""
from __future__ import annotations


def fmt(value, digits: int = 3) -> str:
    """``-`` for a missing value, an integer as it is, anything else with ``digits`` decimals."""
    if value is None:
        return "-"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)
