"""
# Image-based servoing of a free flyer on four points

A free flyer in SE(3) servoed on the image points of a square (the standard IBVS example, as an
`evs.StackScenario`): the image-plane trajectory (u, v) of every point in pixels, with its
start, end and goal, and the camera's path with equal axes and its frame (z: the optical axis)
along the way.
"""

import matplotlib.pyplot as plt

import evs
from evs import ImagePoint, Robot, Stack, StackScenario

square = [(2.0, 0.5, 0.3), (2.0, -0.5, 0.3), (2.0, -0.5, -0.3), (2.0, 0.5, -0.3)]
stack = Stack(Robot.free_flyer(), square, [ImagePoint(i) for i in range(4)])
sc = StackScenario(
    stack,
    initial_pose=(-0.6, 0.4, 0.3, 0.15, -0.1, 0.5),
    desired_pose=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    duration=10.0,
)
tr = evs.simulate(sc, every=5)

fig = plt.figure(figsize=(11, 4.8), constrained_layout=True)
tr.plot_image_plane(fig.add_subplot(1, 2, 1))
tr.plot_path(fig.add_subplot(1, 2, 2, projection="3d"))
