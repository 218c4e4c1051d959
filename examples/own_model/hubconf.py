"""torch.hub entry points of this folder: `torch.hub.load("examples/own_model", "normalized_convolution",
source="local")`, or `--ckpt examples/own_model:normalized_convolution` in chadet-viz."""
dependencies = ["torch"]

from normalized_convolution import build as normalized_convolution  # noqa: E402,F401
