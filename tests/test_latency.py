"""The page's latency trace: a hand move's stages are measured in pipeline order, from the
gizmo update to the scene update that shows the palm moving."""

import numpy as np

from hmc_app.teleop.engine import TeleopEngine
from hmc_app.teleop.latency import STAGES


def test_a_hand_move_is_traced_stage_by_stage_in_pipeline_order():
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.operator.set_mode("cartesian_impedance")
    engine.advance(0.2)
    assert engine.latency.medians() is None
    for k in range(3):
        pos, rot = engine.operator.hand_targets()
        engine.set_hand_target(0, pos[0] + np.array([0.05, 0.0, 0.0]) * (1 if k % 2 == 0 else -1), rot[0])
        for _ in range(50):  # the render loop's part, every 20 ms of simulated time
            engine.advance(0.02)
            engine.latency.scene_sent(engine.snapshot())
            if len(engine.latency.done) > k:
                break
        assert len(engine.latency.done) == k + 1, f"move {k} not traced to the screen"
    for trace in engine.latency.done:
        times = [trace[s] for s in STAGES]
        assert all(t > 0 for t in times) and times == sorted(times), trace
    assert "latency (median of 3 moves)" in engine.latency.text()


def test_a_move_the_palm_never_makes_is_not_reported():
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    pos, rot = engine.operator.hand_targets()
    engine.set_hand_target(0, pos[0] + np.array([0.0005, 0.0, 0.0]), rot[0])  # under the visible 1 mm
    for _ in range(10):
        engine.advance(0.02)
        engine.latency.scene_sent(engine.snapshot())
    assert engine.latency.medians() is None
