"""Camera geometry: back-projection and intrinsics, and coloured point clouds."""
