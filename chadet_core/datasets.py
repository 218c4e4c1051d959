"""One entry per dataset: everything that differs between datasets, in one table.

Two kinds of data, one vocabulary: a dataset belongs to a *world*, `street` (outdoor, LiDAR
points: KITTI and the synthetic street) or `room` (indoor, visual-odometry points: VOID, NYUv2
and the synthetic room). The world picks the shipped weights, the loss weights, the baselines'
settings and the app's colour ranges; `ChadetConfig.for_domain` names the same split `outdoor` /
`indoor` (`DatasetSpec.domain`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from chadet_core.errors import UserInputError

World = Literal["street", "room"]
#: The network preset (`ChadetConfig.for_domain`) of each world.
DOMAIN_OF_WORLD: dict[str, str] = {"street": "outdoor", "room": "indoor"}


@dataclass(frozen=True)
class DatasetSpec:
    """What one dataset needs.

    Attributes:
        name: as the command line and the readers spell it.
        world: `street` or `room` (see the module docstring).
        eval_range: (min, max) metres of the ground truth that counts in the metrics; min 0 means
            any valid (> 0) depth, i.e. KITTI's (0, 100].
        train_crop: (height, width) of the paper's random training crop; None for evaluation-only
            sets.
    """

    name: str
    world: World
    eval_range: tuple[float, float]
    train_crop: tuple[int, int] | None = None

    @property
    def domain(self) -> str:
        return DOMAIN_OF_WORLD[self.world]


_STREET_RANGE, _ROOM_RANGE = (0.0, 100.0), (0.2, 5.0)
DATASETS: dict[str, DatasetSpec] = {spec.name: spec for spec in (
    DatasetSpec("kitti", "street", _STREET_RANGE, (224, 768)),
    DatasetSpec("kitti-val-selection", "street", _STREET_RANGE),
    DatasetSpec("synthetic-street", "street", _STREET_RANGE, (224, 768)),
    DatasetSpec("void", "room", _ROOM_RANGE, (480, 640)),
    DatasetSpec("nyuv2", "room", _ROOM_RANGE, (416, 576)),
    DatasetSpec("synthetic-room", "room", _ROOM_RANGE, (480, 640)),
)}


def dataset_spec(name: str) -> DatasetSpec:
    """The entry of `name`; an unknown name is a `UserInputError` listing the known ones."""
    if name not in DATASETS:
        raise UserInputError(f"unknown dataset {name!r}; known: {', '.join(DATASETS)}")
    return DATASETS[name]
