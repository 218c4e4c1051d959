"""Option parsing shared by several commands."""
from __future__ import annotations

from enum import Enum

from chadet_core.errors import UserInputError


def parse_int_range(text: str, what: str) -> list[int]:
    """'3' -> [3]; '0:8' -> [0..7]; '1000000:1000004' -> those four; '1,5,9' -> [1, 5, 9]."""
    try:
        if ":" in text:
            start, stop = (int(v) for v in text.split(":"))
            values = list(range(start, stop))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError as exc:
        raise UserInputError(f"{what} {text!r} must be N, A:B or a comma list of integers") from exc
    if not values:
        raise UserInputError(f"{what} {text!r} is empty")
    return values


def _parse_pair(text: str, what: str, names: str, example: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise UserInputError(f"{what} {text!r} must look like {names}, e.g. {example}") from exc
    if a <= 0 or b <= 0:
        raise UserInputError(f"{what} {text!r} must be positive")
    return a, b


def parse_hw(text: str, what: str) -> tuple[int, int]:
    """'224x768' -> (224, 768): HEIGHTxWIDTH, as crops are written in the depth-completion papers."""
    return _parse_pair(text, what, "HEIGHTxWIDTH", "224x768")


def parse_scale_range(text: str, what: str = "--scale") -> tuple[float, float]:
    """'0.5:1.0' -> (0.5, 1.0); '0.7' -> (0.7, 0.7): a range of positive resize factors."""
    try:
        values = tuple(float(v) for v in text.split(":"))
    except ValueError as exc:
        raise UserInputError(f"{what} {text!r} must look like LOW:HIGH, e.g. 0.5:1.0") from exc
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or not 0.0 < values[0] <= values[1] < float("inf"):
        raise UserInputError(f"{what} {text!r} must be LOW:HIGH with 0 < LOW <= HIGH, e.g. 0.5:1.0")
    return values


def parse_wh(text: str, what: str) -> tuple[int, int]:
    """'1216x352' -> (1216, 352): WIDTHxHEIGHT, as benchmark image sizes are usually written."""
    return _parse_pair(text, what, "WIDTHxHEIGHT", "1216x352")


class World(str, Enum):
    """The two kinds of data (`chadet_core.datasets`): street (outdoor LiDAR, KITTI-like) or room
    (indoor visual-odometry points, VOID / NYUv2-like)."""

    street = "street"
    room = "room"
