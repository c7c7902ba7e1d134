"""Drive the HMC-Controller from a hand-built RobotState

No simulator runs here. The robot-side model is built from the G1 description, and a
`RobotState` is made by hand, as a real G1's LowState would report it: the home posture
from the robot constants, zero joint velocities, a level IMU, and measured torques equal
to the gravity torques (the arms hold still). The `MetaController` gets one command that
blends all four experts, and then ticks on that one state. The example prints, per joint,
each expert's torque, their blend sum_i g_i tau_i and the torque sent to the motors, and
checks that the sent torque stays within every motor's torque limit.

The first tick is the bumpless start, so the command equals the measured torque. After it,
the weights and profile values ramp (50 ms filter), the torque goes through its low-pass
filter and may change by at most 2 N m per tick. After `--ticks` ticks the sent torque has
settled to the blend, clamped to the motor limits (the default makes the right shoulder
saturate).

Run:
    .venv/bin/python examples/01_controller_from_robot_state.py [--ticks 200] [--weights 0.4 0.2 0.2 0.2]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from hmc_app.control import (
    EXPERTS,
    CartesianImpedanceProfile,
    ControlTargets,
    ExpertProfiles,
    HybridForcePositionProfile,
    MetaController,
)
from hmc_app.robot import (
    HOME_QPOS,
    PALM_SITES,
    UPPER_BODY_JOINTS,
    RobotModel,
    RobotState,
    build_g1_spec,
    posture,
    torque_limits,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ticks", type=int, default=200, help="control ticks (2 ms each) after the first")
    parser.add_argument(
        "--weights",
        type=float,
        nargs=4,
        default=[0.4, 0.2, 0.2, 0.2],
        metavar=("POS", "JOINT", "CART", "HYBRID"),
        help="blend weights g (on the simplex)",
    )
    args = parser.parse_args()

    model = RobotModel(build_g1_spec().compile())  # the upper body in the pelvis frame
    n = len(UPPER_BODY_JOINTS)
    q, dq, imu_quat = posture(HOME_QPOS, UPPER_BODY_JOINTS), np.zeros(n), np.array([1.0, 0.0, 0.0, 0.0])
    model.update(q, dq, imu_quat)
    state = RobotState(
        time=0.0,
        joints=UPPER_BODY_JOINTS,
        q=q,
        dq=dq,
        tau=model.gravity_torques().copy(),
        imu_quat=imu_quat,
        imu_gyro=np.zeros(3),
        imu_acc=np.array([0.0, 0.0, 9.81]),  # standing still: the accelerometer reads -g
        motor_temperature=np.full(n, 35.0),
    )

    controller = MetaController(model)
    first = controller.step(state)  # bumpless start: hold what the motors are applying
    print(
        f"tick 0 ({controller.status.mode}): |tau_ff - tau_measured| max "
        f"{np.abs(first.tau_ff - state.tau).max():.2e} N m"
    )

    # The targets: the right shoulder 0.5 rad forward, the right palm 5 cm forward and 3 cm
    # down; the hybrid expert presses 10 N down with the right palm.
    q_d = q.copy()
    q_d[UPPER_BODY_JOINTS.index("right_shoulder_pitch_joint")] -= 0.5
    palms = [model.frame_pose(site) for site in PALM_SITES]
    palm_position = np.array([p for p, _ in palms]) + [[0.0, 0.0, 0.0], [0.05, 0.0, -0.03]]
    targets = ControlTargets(q_d, palm_position=palm_position, palm_rotation=np.array([r for _, r in palms]))
    profiles = ExpertProfiles(
        cartesian_impedance=CartesianImpedanceProfile.uniform(300.0),
        hybrid=HybridForcePositionProfile.pressing("right", [0.0, 0.0, -1.0], 10.0),
    )
    controller.set_command(targets, profiles, args.weights)

    for k in range(1, args.ticks + 1):
        command = controller.step(dataclasses.replace(state, time=k * controller.dt))
    status = controller.status
    limits = torque_limits(UPPER_BODY_JOINTS)
    blend = status.weights @ controller.expert_torques
    print(
        f"after {args.ticks} ticks ({status.mode}), weights g = "
        + ", ".join(f"{e} {w:.3f}" for e, w in zip(EXPERTS, status.weights))
    )
    print(
        f"{'joint':28s} {'limit':>6s} "
        + " ".join(f"{e[:10]:>10s}" for e in EXPERTS)
        + f" {'blend':>8s} {'sent':>8s}  [N m]"
    )
    for i, joint in enumerate(UPPER_BODY_JOINTS):
        flag = " saturated" if status.saturated[i] else (" rate-limited" if status.rate_limited[i] else "")
        print(
            f"{joint:28s} {limits[i]:6.1f} "
            + " ".join(f"{t:10.2f}" for t in controller.expert_torques[:, i])
            + f" {blend[i]:8.2f} {command.tau_ff[i]:8.2f}{flag}"
        )
    ratio = np.abs(command.tau_ff) / limits
    within = bool((ratio <= 1.0 + 1e-12).all())
    print(
        f"sent torque within motor limits: {within} (largest |tau| / limit = {ratio.max():.3f} "
        f"at {UPPER_BODY_JOINTS[int(ratio.argmax())]})"
    )
    if not within:
        raise SystemExit("a sent torque exceeds its motor limit")


if __name__ == "__main__":
    main()
