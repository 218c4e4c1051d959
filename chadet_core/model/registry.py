"""Named networks, one name each, used everywhere a network is chosen: `chadet-viz train
--network`, the benchmarks, the `network` field of weights files and the model card (as timm
registers its models by name)."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

from chadet_core.errors import UserInputError
from chadet_core.model.config import ChadetConfig, Domain

#: name -> builder of that network's config for a domain.
NETWORKS: dict[str, Callable[..., ChadetConfig]] = {
    "chadet": ChadetConfig.for_domain,      # the shipped network
    "chadet-paper": ChadetConfig.paper,     # the paper-exact network
}
DEFAULT_NETWORK = "chadet"


def network_config(name: str, domain: Domain, **overrides: Any) -> ChadetConfig:
    """The config of network `name` for `domain`, with `overrides` on top."""
    if name not in NETWORKS:
        raise UserInputError(f"unknown network {name!r}: expected one of {', '.join(NETWORKS)}")
    return NETWORKS[name](domain, **overrides)


def network_name(config: ChadetConfig) -> str | None:
    """The registered name of the network `config` builds (training-only settings aside), for
    either domain; None for a network of one's own (other widths, say)."""
    for name, build in NETWORKS.items():
        for domain in ("outdoor", "indoor"):
            if build(domain).same_network(config):
                return name
    return None
