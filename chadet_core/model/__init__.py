"""CHADET network modules."""
from chadet_core.model.attention import HeadAblation
from chadet_core.model.chadet import Chadet, sigmoid_to_depth
from chadet_core.model.config import ChadetConfig
from chadet_core.model.pose import PoseNet
from chadet_core.model.registry import NETWORKS, network_config, network_name
from chadet_core.model.trace import ChadetTrace, HeadTrace, StageTrace

__all__ = ["NETWORKS", "Chadet", "ChadetConfig", "ChadetTrace", "HeadAblation", "HeadTrace", "PoseNet", "StageTrace",
           "network_config", "network_name", "sigmoid_to_depth"]
