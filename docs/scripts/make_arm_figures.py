"""Render each arm holding the 30-degree scope through the trocar, and the software-RCM timings.

* docs/images/arm_<name>.png for lapctl-8, lbr-iiwa and panda: PyBullet (DIRECT,
  TinyRenderer) loads the arm's generated URDF (the file Pinocchio loads), poses
  it at its home, and draws the tissue plane, the trocar (a red ball at the RCM
  point) and the optical axis (a blue line from the tip, 60 mm long);
* docs/images/arm_perf_qp.png: the QP step times of
  ``benchmarks/results/perf_qp/perf_qp_rcm.json``, as ratios to the IBVS-QP step
  timed in the same run.

Run: .venv/bin/python docs/scripts/make_arm_figures.py
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pybullet as p
import pybullet_data
from PIL import Image

from lapctl._files import atomic_path
from lapctl.kinematics import LaparoscopeArm, make_arm

ROOT = Path(__file__).resolve().parents[2]
IMAGES = ROOT / "docs" / "images"
RECORD = ROOT / "benchmarks" / "results" / "perf_qp" / "perf_qp_rcm.json"
ARMS = ("lapctl-8", "lbr-iiwa", "panda")
ANGLE = 30
#: Where each view looks from (yaw, pitch in degrees, distance in m) and at.
VIEWS = {
    "lapctl-8": (50.0, -20.0, 1.3, (-0.2, 0.0, 0.15)),
    "lbr-iiwa": (50.0, -20.0, 1.8, (-0.3, 0.0, 0.35)),
    "panda": (50.0, -20.0, 1.8, (-0.3, 0.0, 0.35)),
}


def render(name: str, width: int = 640, height: int = 480) -> np.ndarray:
    arm = make_arm(name, scope_angle_deg=ANGLE)
    cid = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        p.loadURDF("plane.urdf", physicsClientId=cid)  # the tissue plane z = 0
        body = p.loadURDF(str(arm.urdf_path), useFixedBase=True, physicsClientId=cid)
        joints = {}
        links = {}
        for j in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, j, physicsClientId=cid)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        values = dict(zip(arm.active_joint_names, arm.home(), strict=True))
        if isinstance(arm, LaparoscopeArm):
            values.update(arm.setup_joint_values)
        for jname, value in values.items():
            p.resetJointState(body, joints[jname], float(value), physicsClientId=cid)
        ball = p.createVisualShape(
            p.GEOM_SPHERE, radius=0.012, rgbaColor=(0.9, 0.1, 0.1, 1), physicsClientId=cid
        )
        p.createMultiBody(0, -1, ball, basePosition=arm.rcm_point.tolist(), physicsClientId=cid)
        T = arm.camera_pose(arm.home())
        tip, view = T[:3, 3], T[:3, 2]
        for k in range(1, 7):  # the optical axis as a row of small blue balls
            dot = p.createVisualShape(
                p.GEOM_SPHERE, radius=0.004, rgbaColor=(0.1, 0.3, 0.9, 1), physicsClientId=cid
            )
            p.createMultiBody(
                0, -1, dot, basePosition=(tip + 0.01 * k * view).tolist(), physicsClientId=cid
            )
        yaw, pitch, dist, target = VIEWS[name]
        view_m = p.computeViewMatrixFromYawPitchRoll(target, dist, yaw, pitch, 0, 2)
        proj = p.computeProjectionMatrixFOV(45, width / height, 0.05, 10)
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view_m, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid
        )
    finally:
        p.disconnect(cid)
    return np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))[:, :, :3]


def perf_figure() -> Path:
    record = json.loads(RECORD.read_text())
    rows = record["rcm_follower"]
    labels = [f"{r['arm']}\n{r['variant']}" for r in rows]
    ratios = [r["ratio_to_ibvs_daqp"] for r in rows]
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.bar(range(len(rows)), ratios, color=["#4c72b0", "#8fa8d0", "#c8d3e8"] * 2)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylim(0, 2.7)
    ax.axhline(100.0 / 43.2, color="tab:red", lw=0.8, ls="--")
    ax.text(
        len(rows) - 0.5,
        100.0 / 43.2,
        "100 us at the recorded IBVS-QP speed",
        color="tab:red",
        ha="right",
        va="bottom",
        fontsize=8,
    )
    ax.set_xticks(range(len(rows)), labels, fontsize=7)
    ax.set_ylabel("QP step / IBVS-QP step\n(same run)")
    ax.set_title("RcmFollower.qp_step on the 7-joint arms (30 degree scope)", fontsize=9)
    fig.tight_layout()
    out = IMAGES / "arm_perf_qp.png"
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return out


def main() -> None:
    IMAGES.mkdir(parents=True, exist_ok=True)
    for name in ARMS:
        out = IMAGES / f"arm_{name}.png"
        with atomic_path(out, suffix=".png") as tmp:
            Image.fromarray(render(name)).save(tmp)
        print(f"wrote {out}")
    print(f"wrote {perf_figure()}")


if __name__ == "__main__":
    main()
