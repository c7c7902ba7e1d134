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


def test_the_camera_view_draws_the_estimated_palm_force_where_the_hand_is_in_view():
    """The right hand in view pressing down on nothing: an arrow for a 30 N force at the
    right palm changes the image only around where the palm projects (the head camera's own
    projection of the palm site), in the estimate's orange; a force under the threshold
    draws nothing."""

    from hmc_app.robot.g1_constants import HEAD_CAMERA
    from hmc_app.teleop.camera_panel import MIN_ARROW_FORCE

    engine = TeleopEngine("lift_bottle", realtime=False)
    pos, rot = engine.operator.hand_targets()
    engine.set_hand_target(1, pos[1] + np.array([0.05, 0.0, 0.08]), rot[1])
    engine.advance(0.6)
    snap = engine.snapshot()
    h, w = engine.session.robot.camera_size
    view = HeadCameraView(engine.sim.model, (h, w))
    try:
        plain = view.render(snap).astype(int)
        faint = view.render(snap, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5 * MIN_ARROW_FORCE]])).astype(int)
        drawn = view.render(snap, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 30.0]])).astype(int)
        d, m = view.data, view.model
        cam = m.camera(HEAD_CAMERA).id
        # the palm site in the camera frame (MuJoCo cameras look along -z, y up)
        rel = d.cam_xmat[cam].reshape(3, 3).T @ (snap.palm_pos[1] - d.cam_xpos[cam])
    finally:
        view.close()
    assert np.array_equal(plain, faint)
    changed = np.abs(drawn - plain).sum(axis=2) > 30
    assert changed.sum() > 20, changed.sum()
    assert rel[2] < 0  # in front of the camera
    f = 0.5 * h / np.tan(np.radians(engine.sim.model.cam_fovy[cam]) / 2)
    u, v = w / 2 + f * rel[0] / -rel[2], h / 2 - f * rel[1] / -rel[2]
    rows, cols = np.nonzero(changed)
    assert np.hypot(cols - u, rows - v).min() < 8  # the arrow starts at the palm
    colour = drawn[changed].mean(axis=0)
    assert colour[0] > colour[1] > colour[2], colour  # orange
