"""Gradient health: every module group of the networks we build gets a gradient Adam can use."""
from __future__ import annotations

import pytest
import torch

from chadet_core.model import Chadet, ChadetConfig
from chadet_core.training.health import format_report, parameter_groups, sparse_l1_gradient_rms, starved_groups
from chadet_core.model.inputs import synthetic_inputs


@pytest.mark.parametrize("config", [ChadetConfig.for_domain("outdoor"), ChadetConfig.for_domain("indoor"),
                                    ChadetConfig.paper("outdoor"), ChadetConfig.paper("indoor")],
                         ids=["outdoor", "indoor", "paper-outdoor", "paper-indoor"])
def test_no_parameter_group_is_starved(config):
    torch.manual_seed(0)
    net = Chadet(config).eval()
    report = sparse_l1_gradient_rms(net, *synthetic_inputs(2, 64, 96, seed=1))
    assert set(report) == set(parameter_groups(net))
    assert {"decoder_s16", "decoder_s2", "depth_encoder", "output_head"} <= set(report)
    assert starved_groups(report) == [], format_report(report)
    # The network is left as it was: no gradients, same mode.
    assert all(p.grad is None for p in net.parameters()) and not net.training


def test_a_starved_network_is_reported():
    # Zero depth heads pass the decoder no gradient at all (the bug of release 2).
    torch.manual_seed(0)
    net = Chadet()
    with torch.no_grad():
        for head in [net.output_head, *net.stage_heads]:
            head.weight.zero_()
    report = sparse_l1_gradient_rms(net, *synthetic_inputs(1, 32, 48))
    starved = starved_groups(report)
    assert "decoder_s2" in starved and "depth_encoder" in starved and "output_head" not in starved
    assert "STARVED" in format_report(report).splitlines()[list(report).index("decoder_s2")]
