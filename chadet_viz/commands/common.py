"""Option parsing shared by several commands."""
from __future__ import annotations


def parse_int_range(text: str, what: str) -> list[int]:
    """'3' -> [3]; '0:8' -> [0..7]; '1000000:1000004' -> those four; '1,5,9' -> [1, 5, 9]."""
    try:
        if ":" in text:
            start, stop = (int(v) for v in text.split(":"))
            values = list(range(start, stop))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{what} {text!r} must be N, A:B or a comma list of integers") from None
    if not values:
        raise ValueError(f"{what} {text!r} is empty")
    return values


def parse_hw(text: str, what: str) -> tuple[int, int]:
    """'224x768' -> (224, 768): HEIGHTxWIDTH, as crops are written in the depth-completion papers."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{what} {text!r} must look like HEIGHTxWIDTH, e.g. 224x768") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"{what} {text!r} must be positive")
    return h, w
