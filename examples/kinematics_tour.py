"""A tour of the arm's kinematics: joints, camera pose, Jacobian, RCM error.

Run with ``python examples/kinematics_tour.py`` (needs only Pinocchio, no simulator).
"""

import numpy as np

from lapctl.kinematics import DISCRETE_ACTIONS, LaparoscopeArm, apply_action


def main() -> None:
    """Print the arm's joints, its camera pose at home and after one action."""
    np.set_printoptions(precision=4, suppress=True)
    arm = LaparoscopeArm()
    print("active joints:", ", ".join(arm.active_joint_names))
    print("lower limits: ", arm.lower)
    print("upper limits: ", arm.upper)
    print("trocar (RCM) point [m]:", arm.rcm_point)

    q = arm.home()
    world_T_camera = arm.camera_pose(q)
    print("home q:", q)
    print("camera position at home [m]:", world_T_camera[:3, 3])
    print("camera optical axis (z) in world:", world_T_camera[:3, 2])

    jacobian = arm.camera_jacobian(q)  # (6, 4), camera frame, rows [v; w]
    print("camera Jacobian shape:", jacobian.shape)
    print(jacobian)

    # The Jacobian predicts the camera's motion for a small joint step.
    dq = np.array([1e-6, -1e-6, 0.0, 1e-6])
    moved = arm.camera_pose(q + dq)
    predicted = jacobian[:3] @ dq  # linear velocity in the camera frame
    actual = world_T_camera[:3, :3].T @ (moved[:3, 3] - world_T_camera[:3, 3])
    print(f"Jacobian prediction error for a 1e-6 step: {np.abs(predicted - actual).max():.2e} m")

    # Each of the paper's six actions keeps the scope through the trocar.
    for index, step in enumerate(DISCRETE_ACTIONS):
        q_next = apply_action(arm, q, index)
        unit = "m" if step.name.startswith("joint8") else "rad"
        print(
            f"action {index} ({step.name}, {step.delta:+.4f} {unit}): "
            f"camera at {arm.camera_pose(q_next)[:3, 3]}, rcm error {arm.rcm_error(q_next):.1e} m"
        )


if __name__ == "__main__":
    main()
