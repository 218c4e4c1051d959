import math

import torch

from chadet_core.model import PoseNet
from chadet_core.model.pose import axis_angle_to_matrix


def test_axis_angle_matches_a_known_rotation():
    T = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, math.pi / 2]]), torch.tensor([[1.0, 2.0, 3.0]]))
    expected = torch.tensor([[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]])
    torch.testing.assert_close(T[0], expected, atol=1e-6, rtol=0)


def test_zero_rotation_is_identity():
    T = axis_angle_to_matrix(torch.zeros(2, 3), torch.zeros(2, 3))
    torch.testing.assert_close(T, torch.eye(4).expand(2, 4, 4))


def test_pose_net_starts_near_identity_with_rigid_output():
    torch.manual_seed(0)
    net = PoseNet()
    T = net(torch.rand(2, 3, 96, 128), torch.rand(2, 3, 96, 128))
    assert T.shape == (2, 4, 4)
    R = T[:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-5, rtol=0)
    assert (T[:, :3, :3] - torch.eye(3)).abs().max() < 0.05
    T.sum().backward()
    assert all(p.grad is not None for p in net.parameters())
