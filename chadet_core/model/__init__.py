"""CHADET network modules."""
from chadet_core.model.attention import HeadAblation
from chadet_core.model.chadet import Chadet, sigmoid_to_depth
from chadet_core.model.config import ChadetConfig
from chadet_core.model.pose import PoseNet
from chadet_core.model.trace import ChadetTrace, HeadTrace, StageTrace

__all__ = ["Chadet", "ChadetConfig", "ChadetTrace", "HeadAblation", "HeadTrace", "PoseNet", "StageTrace", "sigmoid_to_depth"]
