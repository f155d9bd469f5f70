"""Scripted experts with discrete strategies (modes) whose average fails: the multimodal demonstrations of the testbed.

A flow or diffusion sampler with one denoising step returns about the conditional mean of its training actions
(at t = 0 the velocity is E[x1] - x0, so one Euler step lands on E[x1 | o]). When the demonstrations hold two
strategies and their mean is a failing action, few steps fail and more steps succeed: the regime of π0 at K0 = 10.

``wall-side`` (Meta-World ``reach-wall``, ``push-wall``, ``pick-place-wall``): per episode the expert picks
one side of the wall at random and carries the hand (reach) or the held puck (push, pick-place) around it, low
(below the wall's top), then to the goal. Both sides succeed; their average runs into the middle of the wall.
The mode is chosen from the expert's own generator, never from the state, so the first queries are ambiguous.
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.errors import EqrlError

# The wall of the three Meta-World wall tasks: body at (0.1, 0.75, 0.06), box half-sizes (0.12, 0.01, 0.06).
WALL_X = (-0.02, 0.22)
WALL_Y = (0.74, 0.76)
WALL_TASKS = ("reach-wall-v3", "push-wall-v3", "pick-place-wall-v3")  # and their -strict-v3 variants
STRATEGIES = {"wall-side": ("left", "right")}


def check_strategy(strategy: str, task: str, flag: str = "--modes") -> None:
    if strategy not in STRATEGIES:
        raise EqrlError(flag, f"unknown strategy {strategy!r}; expected one of: {', '.join(STRATEGIES)}")
    from eqrl_offline.sim.tasks import base_task

    if base_task(task) not in WALL_TASKS:
        raise EqrlError(flag, f"{strategy} needs a task with a wall ({', '.join(WALL_TASKS)}), not {task!r}")


PHASE_RULES = ("band", "shadow")


def phase_rule(task: str, rule: str = "band", flag: str = "--method"):
    """A wall task's critical phase as a function of the observation batch (a privileged schedule's rule).

    The carried point p is the hand (obs[0:3]) on reach-wall and the object (obs[4:7]) on push-wall and
    pick-place-wall; B is the expert's branch point, where the two strategies part.
    - ``band``: B_y - 5 cm <= p_y <= the wall's back + 6 cm (the stretch where a blend of the modes meets the wall);
    - ``shadow``: in that band, p within the wall's x span (± 1 cm: it has not yet turned past an end), and, on the
      object tasks, the hand within 4.5 cm of the object (carrying it: about 3-4 cm while the fingers hold it;
      not still reaching for it)."""
    from eqrl_offline.sim.tasks import base_task

    name = base_task(task)
    if name not in WALL_TASKS:
        raise EqrlError(flag, f"a privileged phase schedule needs a wall task ({', '.join(WALL_TASKS)}), not {task!r}")
    if rule not in PHASE_RULES:
        raise EqrlError(flag, f"phase rule {rule!r} is unknown; expected one of {', '.join(PHASE_RULES)}")
    back = route_clearance(task)[1]
    y0, y1 = WALL_Y[0] - back - 0.05, WALL_Y[1] + 0.06
    reach = name == "reach-wall-v3"

    def critical(obs: np.ndarray) -> np.ndarray:
        p = obs[:, 0:3] if reach else obs[:, 4:7]
        hard = (p[:, 1] >= y0) & (p[:, 1] <= y1)
        if rule == "shadow":
            hard &= (p[:, 0] >= WALL_X[0] - 0.01) & (p[:, 0] <= WALL_X[1] + 0.01)
            if not reach:
                hard &= np.linalg.norm(obs[:, 0:3] - obs[:, 4:7], axis=1) <= 0.045
        return hard

    return critical


def route_clearance(task: str) -> tuple[float, float]:
    """(front, back): how far in front of the wall the expert's diagonal ends, and where its branch point B is
    (``WallSideExpert.CLEARANCE``, and a harder variant's ``branch_back``, ``sim/metaworld_env.WALL_VARIANTS``)."""
    from eqrl_offline.sim.tasks import base_task, task_variant

    front, back = WallSideExpert.CLEARANCE.get(base_task(task), (0.03, WALL_Y[0] - WallSideExpert.BRANCH_Y))
    return front, task_variant(task)[1].get("branch_back", back)


def _move(cur: np.ndarray, to: np.ndarray, p: float = 10.0, cap: float = 1.0) -> np.ndarray:
    """A proportional step toward ``to`` along the straight line (Meta-World's experts clip each axis instead,
    which bends a diagonal); the largest axis is at most ``cap``."""
    d = p * (np.asarray(to, dtype=np.float64) - cur)
    peak = float(np.max(np.abs(d)))
    return d * (cap / peak) if peak > cap else d


class WallSideExpert:
    """Around the wall on the side ``mode`` (0 = left, 1 = right), ``margin`` clear of its end, at height ``low``.

    The carried point is the hand (reach-wall) or the puck (push-wall, pick-place-wall, after a grasp). Its route
    is shared until the branch point B, in front of the middle of the wall, where the expert waits ``wait`` steps
    (drawn per episode: wait-then-go against go-at-once); from B it heads diagonally for the chosen end of the
    wall, goes forward past it, then straight to the goal. The average of the two diagonals is straight ahead, into
    the wall a few centimetres from B, so a blend of the two strategies fails at once; and while the hand waits at
    B nothing in the state tells the side, so every query there is a fresh chance to blend.
    """

    BRANCH_Y = WALL_Y[0] - 0.07  # B: in front of the wall's middle
    # How far in front of the wall the diagonal ends, and where B is. The fingers reach about 2.5 cm ahead of the
    # hand; pushing at table height, the wrist reaches about 5 cm ahead of the puck, so push-wall keeps further back.
    # push-wall's (5 cm, 12 cm) and its 4.5 cm margin are as tight as its expert stays at 100 % (30 of 30 seeds; 4 cm
    # drops it to 93 %): with the earlier (7 cm, 14 cm) and 5.5 cm, long open-loop chunks cost nothing and C did not
    # matter (criterion (d) of reports/testbed.md failed at a 0.04 spread).
    CLEARANCE = {"push-wall-v3": (0.05, 0.12)}

    def __init__(self, task: str, margin: float | None = None, low: float = 0.06, grasp_steps: int = 8):
        from eqrl_offline.sim.tasks import base_task

        check_strategy("wall-side", task)
        self.front, self.back = route_clearance(task)
        task = base_task(task)
        margin = 0.045 if margin is None else margin
        self.task, self.margin, self.low, self.grasp_steps = task, margin, low, grasp_steps
        self.mode = 0
        self.phase = "reach"
        self.stage = "to-branch"
        self.grasped_for = 0

    def start_episode(self, mode: int, wait: int = 0) -> None:
        self.mode = int(mode)
        self.wait = int(wait)
        self.phase = "reach" if self.task != "reach-wall-v3" else "carry"
        self.stage = "to-branch"
        self.grasped_for = 0

    def side_x(self) -> float:
        return WALL_X[0] - self.margin if self.mode == 0 else WALL_X[1] + self.margin

    def route(self, p: np.ndarray, goal: np.ndarray, z: float) -> np.ndarray:
        """Where the carried point ``p`` heads next (the route's stage is the expert's memory)."""
        xs, mid = self.side_x(), 0.5 * (WALL_X[0] + WALL_X[1])
        front, back = self.front, self.back
        branch = np.array([mid, WALL_Y[0] - back, z])
        if self.stage == "to-branch":
            if np.linalg.norm(p[:2] - branch[:2]) > 0.015 or abs(p[2] - z) > 0.02:
                return branch
            self.stage = "wait"
        if self.stage == "wait":
            if self.wait > 0:
                self.wait -= 1
                return branch
            self.stage = "diagonal"
        if self.stage == "diagonal":
            if abs(p[0] - xs) > 0.015:
                return np.array([xs, WALL_Y[0] - front, z])
            self.stage = "past"
        if self.stage == "past":
            if p[1] < WALL_Y[1] + 0.06:
                return np.array([xs, WALL_Y[1] + 0.08, z])
            self.stage = "goal"
        return goal

    def act(self, obs: np.ndarray) -> np.ndarray:
        hand, obj, goal = obs[:3], obs[4:7], obs[-3:]
        a = np.zeros(4)
        if self.task == "reach-wall-v3":  # fingers closed, the hand above the task's puck, still below the wall's top
            a[:3] = _move(hand, self.route(hand, goal, self.low + 0.03))
            a[3] = 1.0
            return a
        puck = obj + np.array([-0.005, 0.0, 0.0])
        if self.phase == "reach":  # above the puck, then down onto it
            if np.linalg.norm(hand[:2] - puck[:2]) > 0.015:
                a[:3] = _move(hand, puck + [0.0, 0.0, 0.1])
                return a
            if abs(hand[2] - puck[2]) > 0.04:
                a[:3] = _move(hand, puck + [0.0, 0.0, 0.03])
                return a
            self.phase = "grasp"
        if self.phase == "grasp":  # close the fingers, standing still
            self.grasped_for += 1
            if self.grasped_for >= self.grasp_steps:
                self.phase = "carry"
            return np.array([0.0, 0.0, 0.0, 1.0])
        z = obj[2] if self.task == "push-wall-v3" else self.low
        target = self.route(obj, goal, z)
        if self.task == "push-wall-v3":
            target[2] = obj[2]
        a[:3] = _move(hand, target + (hand - obj))
        a[3] = 1.0
        return a
