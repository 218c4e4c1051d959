"""Dataset readers: each yields `Frame`s."""
from chadet_core.data.frame import Frame, FrameId

__all__ = ["Frame", "FrameId"]
