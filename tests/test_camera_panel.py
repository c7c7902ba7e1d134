"""The page's head-camera view, rendered from a snapshot by a renderer of its own, shows
what the robot's head camera shows (the simulator's own render of the same state)."""

import numpy as np

from hmc_app.teleop.camera_panel import HeadCameraView
from hmc_app.teleop.engine import TeleopEngine


def test_the_panels_view_is_the_head_cameras_image_of_the_same_state():
    engine = TeleopEngine("lift_bottle", realtime=False)
    pos, rot = engine.operator.hand_targets()
    engine.set_hand_target(1, pos[1] + np.array([0.05, 0.0, 0.08]), rot[1])  # the right hand into view
    engine.advance(0.6)
    truth = engine.session.robot.render_head_camera()  # the simulator's renderer, its own MjData
    view = HeadCameraView(engine.sim.model, engine.session.robot.camera_size)
    try:
        image = view.render(engine.snapshot())
        first = view.render(engine.snapshot())
    finally:
        view.close()
    assert image.shape == truth.shape and image.dtype == np.uint8
    assert np.abs(image.astype(int) - truth.astype(int)).mean() < 1.0  # same picture
    assert np.array_equal(image, first)
    before = image
    pos, rot = engine.operator.hand_targets()
    engine.set_hand_target(1, pos[1] + np.array([0.0, 0.15, 0.1]), rot[1])
    engine.advance(0.8)  # the hand moved across the view: the view follows it
    view = HeadCameraView(engine.sim.model, engine.session.robot.camera_size)
    try:
        after = view.render(engine.snapshot())
    finally:
        view.close()
    assert np.abs(after.astype(int) - engine.session.robot.render_head_camera().astype(int)).mean() < 1.0
    assert image.std() > 5  # not a blank frame
    assert np.abs(before.astype(int) - after.astype(int)).mean() > 0.5
