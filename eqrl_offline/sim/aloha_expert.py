"""Scripted bimanual experts for gym-aloha's transfer-cube and insertion, in joint space.

The ALOHA/ACT scripted data were end-effector waypoints driven through the mocap welds of the end-effector scenes,
the joint trajectory recorded there and replayed in the joint-control scene. Here the same waypoints are turned
into joint targets by inverse kinematics on the joint scene's own model and executed directly in the joint-control
scene, whose reward (4 = success) decides success. The mocap weld of gym-aloha's end-effector scenes does not hold
the commanded pose here: the arms' joint friction leaves the fingertips centimetres away from it, and the cube is
pushed instead of grasped. The IK path has no such gap, and the action recorded is the action executed.

A waypoint is (t, tip position, (pitch, roll), gripper): the pinch point between the fingertips, the gripper
pitched down by ``pitch`` degrees while pointing away from its arm's base, rolled by ``roll`` degrees about its
pointing axis, and the gripper command in [0, 1] (1 open). Between waypoints every entry is linear in t.

Modes (``--modes``), one drawn per episode and recorded in the dataset's metadata:
- insertion ``peg-roll``: the right gripper pinches the peg with roll 0 or roll 180 (wrist rotate 0 or pi). Their
  average, roll 90, closes the fingers along the peg's 12 cm length, which the gripper cannot span.
- transfer-cube ``handover-roll``: the left gripper takes the cube rolled +90 or -90 (pinching its top and bottom).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np

from eqrl_offline.errors import EqrlError

TIP = np.array([0.14, 0.0, 0.0])  # the pinch point in the gripper_link frame (the fingertips end at x = 0.154)
BASE_XY = {"left": np.array([-0.469, 0.5]), "right": np.array([0.469, 0.5])}  # the arms' bases (vx300s_*.xml)
ARM_Q = {"left": slice(0, 6), "right": slice(8, 14)}  # the six arm joints of each side in qpos / qvel
ACTION_OFF = {"left": 0, "right": 7}  # [6 joints, gripper] per side in the 14-d action
START_TIP = {"left": (-0.163, 0.5, 0.28), "right": (0.163, 0.5, 0.28)}  # about where START_ARM_POSE puts it
EPISODE_STEPS = 400
INSERT_REPLAN_T = 230  # insertion: the peg is aligned with the socket as both are held, before it goes in

MODES = {"transfer-cube": {"handover-roll": ("roll+90", "roll-90")}, "insertion": {"peg-roll": ("roll0", "roll180")}}
DEFAULT_MODE = {"transfer-cube": "roll+90", "insertion": "roll0"}


def check_modes(task: str, modes: str | None, flag: str = "--modes") -> None:
    if modes is not None and modes not in MODES.get(task, {}):
        have = ", ".join(MODES.get(task, {})) or "none"
        raise EqrlError(flag, f"aloha:{task} has no expert modes {modes!r}; expected one of: {have}")


class ArmIK:
    """Damped least squares on one arm's six joints of gym-aloha's joint scene (kinematics only, its own MjData)."""

    def __init__(self, xml_name: str):
        import mujoco
        from gym_aloha.constants import ASSETS_DIR, START_ARM_POSE

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / xml_name))
        self.data = mujoco.MjData(self.model)
        self.start = np.asarray(START_ARM_POSE, dtype=np.float64)
        self.body = {s: self.model.body(f"vx300s_{s}/gripper_link").id for s in ARM_Q}
        self.reset()

    def reset(self) -> None:
        self.data.qpos[:16] = self.start

    @staticmethod
    def frame(side: str, pitch_deg: float, roll_deg: float, tip_xy) -> np.ndarray:
        """The gripper_link rotation: x along the pointing axis, y the fingers' closing axis, z = x × y."""
        h = np.asarray(tip_xy, dtype=np.float64) - BASE_XY[side]
        h = h / max(np.linalg.norm(h), 1e-9)
        p, r = np.deg2rad(pitch_deg), np.deg2rad(roll_deg)
        a = np.array([np.cos(p) * h[0], np.cos(p) * h[1], -np.sin(p)])
        c = np.array([-h[1], h[0], 0.0])
        c = np.cos(r) * c + np.sin(r) * np.cross(a, c)
        return np.stack([a, c, np.cross(a, c)], axis=1)

    def solve(self, side: str, tip: np.ndarray, rot: np.ndarray, iters: int = 30) -> np.ndarray:
        """Arm joints that put the pinch point at ``tip`` with orientation ``rot``, warm-started from the last solve:
        dq = Jᵀ (J Jᵀ + λ I)⁻¹ e, e = [position error, 0.2 · rotation error (quaternion log)]."""
        mj, m, d = self._mj, self.model, self.data
        q, b = ARM_Q[side], self.body[side]
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        qt, qc, er = np.zeros(4), np.zeros(4), np.zeros(3)
        mj.mju_mat2Quat(qt, np.ascontiguousarray(rot).ravel())
        for _ in range(iters):
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            cur = d.xmat[b].reshape(3, 3)
            pt = d.xpos[b] + cur @ TIP
            mj.mju_mat2Quat(qc, d.xmat[b])
            mj.mju_subQuat(er, qt, qc)
            e = np.concatenate([tip - pt, 0.2 * (cur @ er)])
            if np.linalg.norm(e) < 1e-6:
                break
            mj.mj_jac(m, d, jp, jr, pt, b)
            jac = np.concatenate([jp[:, q], 0.2 * jr[:, q]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), e)
            d.qpos[q] = np.clip(d.qpos[q] + dq, m.jnt_range[q, 0], m.jnt_range[q, 1])
        return d.qpos[q].copy()


def lerp(waypoints: list, t: float) -> tuple[np.ndarray, tuple[float, float], float]:
    for (t0, p0, f0, g0), (t1, p1, f1, g1) in pairwise(waypoints):
        if t0 <= t <= t1:
            a = (t - t0) / max(t1 - t0, 1)
            pose = (1 - a) * np.asarray(f0, float) + a * np.asarray(f1, float)
            return (1 - a) * np.asarray(p0, float) + a * np.asarray(p1, float), (pose[0], pose[1]), (1 - a) * g0 + a * g1
    _, p, f, g = waypoints[-1]
    return np.asarray(p, float), (f[0], f[1]), g


def plan_transfer_cube(box_xy, handover_roll: float, meet=(0.05, 0.5, 0.25)) -> dict[str, list]:
    """Right: over the cube, down, pinch (pitch 60), carry it level to the meeting point; left: from -x, rolled
    ±90 so its fingers take the cube's top and bottom, close; then the right opens and both withdraw."""
    box, meet = np.array([box_xy[0], box_xy[1], 0.02]), np.asarray(meet, float)
    rs, ls, hr = START_TIP["right"], START_TIP["left"], handover_roll
    right = [(0, rs, (6, 0), 0), (40, rs, (6, 0), 1), (80, box + [0, 0, 0.1], (60, 0), 1), (110, box, (60, 0), 1),
             (130, box, (60, 0), 0), (140, box, (60, 0), 0), (200, meet, (0, 0), 0), (270, meet, (0, 0), 0),
             (285, meet, (0, 0), 1), (330, meet + [0.12, 0, 0], (0, 0), 1), (400, meet + [0.12, 0, 0], (0, 0), 1)]
    hold = meet + [-0.005, 0, 0]
    left = [(0, ls, (6, 0), 0), (120, ls, (6, 0), 0), (150, ls, (6, hr / 2), 1), (210, meet + [-0.1, 0, 0], (0, hr), 1),
            (240, hold, (0, hr), 1), (260, hold, (0, hr), 0), (300, hold, (0, hr), 0),
            (340, meet + [-0.1, 0, 0.02], (0, hr), 0), (400, meet + [-0.1, 0, 0.02], (0, hr), 0)]
    return {"left": left, "right": right}


def plan_insertion(peg_xy, socket_xy, peg_roll: float, meet=(-0.03, 0.5, 0.2)) -> dict[str, list]:
    """Left pinches the socket 3 cm behind its centre, right the peg 2.5 cm ahead of its centre (pitch 60 both);
    both lift to the meeting point, the peg 17 cm off the socket's mouth, then the right pushes it in until its
    end passes the pin's. ``INSERT_REPLAN_T`` shifts the right's remaining targets by the held objects' offset."""
    peg, sock, s = np.array([peg_xy[0], peg_xy[1], 0.015]), np.array([socket_xy[0], socket_xy[1], 0.025]), np.asarray(meet, float)
    gp, gs, r = np.array([0.025, 0, 0]), np.array([-0.03, 0, 0]), peg_roll
    rs, ls = START_TIP["right"], START_TIP["left"]
    pre, home = s + [0.17, 0, 0.01] + gp, s + [0.03, 0, 0.01] + gp
    right = [(0, rs, (6, 0), 0), (30, rs, (6, 0), 1), (80, peg + gp + [0, 0, 0.1], (60, r), 1), (110, peg + gp, (60, r), 1),
             (130, peg + gp, (60, r), 0), (140, peg + gp, (60, r), 0), (200, pre, (60, r), 0), (230, pre, (60, r), 0),
             (300, home, (60, r), 0), (400, home, (60, r), 0)]
    left = [(0, ls, (6, 0), 0), (30, ls, (6, 0), 1), (80, sock + gs + [0, 0, 0.1], (60, 0), 1), (110, sock + gs, (60, 0), 1),
            (130, sock + gs, (60, 0), 0), (140, sock + gs, (60, 0), 0), (200, s + gs, (60, 0), 0), (400, s + gs, (60, 0), 0)]
    return {"left": left, "right": right}


class AlohaExpert:
    """``act(obs)`` once per control step from the episode's first observation on (obs = [qpos (14), objects]).

    Same interface as the Meta-World expert (``start_episode``, ``act``, ``mode``, ``wait``): a mode is drawn per
    episode from ``rng`` when ``modes`` is given (``mode`` names it), else the task's default mode is used throughout
    (``mode`` is None)."""

    def __init__(self, task: str, rng: np.random.Generator, modes: str | None = None):
        check_modes(task, modes)
        self.task, self.rng, self.modes = task, rng, modes
        self.ik = ArmIK("bimanual_viperx_insertion.xml" if task == "insertion" else "bimanual_viperx_transfer_cube.xml")
        self.mode: str | None = None
        self.wait = 0
        self._plan: dict | None = None

    def start_episode(self) -> None:
        if self.modes:
            names = MODES[self.task][self.modes]
            self.mode = names[int(self.rng.integers(len(names)))]
        self.ik.reset()
        self._plan, self._t, self._shift = None, 0, np.zeros(3)

    def _make_plan(self, obj: np.ndarray) -> dict:
        mode = self.mode or DEFAULT_MODE[self.task]
        if self.task == "insertion":
            return plan_insertion(obj[0:2], obj[7:9], 180.0 if mode == "roll180" else 0.0)
        return plan_transfer_cube(obj[0:2], 90.0 if mode == "roll+90" else -90.0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obj = np.asarray(obs[14:], dtype=np.float64)
        if self._plan is None:
            self._plan = self._make_plan(obj)
        if self.task == "insertion" and self._t == INSERT_REPLAN_T:
            self._shift = np.array([0.0, obj[8] - obj[1], obj[9] - obj[2]])  # socket centre - peg centre in y, z
        action = np.zeros(14)
        for side in ("left", "right"):
            tip, (pitch, roll), grip = lerp(self._plan[side], self._t)
            if side == "right":
                tip = tip + self._shift
            o = ACTION_OFF[side]
            action[o:o + 6] = self.ik.solve(side, tip, self.ik.frame(side, pitch, roll, tip[:2]))
            action[o + 6] = grip
        self._t += 1
        return action
