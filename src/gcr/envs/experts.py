"""Scripted policies: noisy experts, near-miss failures and random motion.

Experts read ground truth through ``env.expert_state()`` and move through waypoints
(approach, descend, grasp, lift, carry, lower, release; on coffee then push the lid shut).
Per-episode noise (waypoint offsets, speed, pauses, action noise) makes every demo different.
``near_miss`` episodes end with the arm
at the goal pose *without* the task done: the grasp misses the object, or the object is put
down beside its target. They are the reward hack of the paper's Figure 1 and the negatives GCR
learns from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcr.envs.base import GcrEnv
from gcr.errors import GcrError

POLICY_KINDS = ("expert", "near_miss", "random")
#: Phases in which the fingers hold the object (or close on where it should be).
HOLDING_PHASES = ("close", "lift", "carry", "lower", "hold")


@dataclass(frozen=True)
class TaskPlan:
    object_key: str  # expert_state key of the object to grasp
    grasp_dz: float  # grasp height relative to the object position
    lift: float  # height above the table-level object position to carry at
    place: bool  # carry to expert_state["place_pos"] and release
    place_dz: float = 0.0  # release height above place_pos
    yaw_period: float = 0.0  # 0: no yaw alignment; else align to object yaw modulo this
    metres_per_action: float = 0.05
    close_steps: int = 3  # minimum steps to close/open the gripper
    quat_key: str = ""
    carry_key: str = ""  # expert_state key of the point to bring over place_pos (default: object_key)
    miss_place: tuple[float, float] = (0.1, 0.16)  # near-miss: metres beside the target the object goes
    miss_grasp: tuple[float, float] = (0.06, 0.09)  # near-miss: metres beside the object the fingers close
    miss_place_angle: float | None = None  # direction of a misplacement (None: any); one the arm can reach
    place_noise: float = 0.004  # std (metres) of the per-episode offset from the place target
    lid: bool = False  # after placing, close a hinged lid (coffee): see ScriptedPolicy._lid
    # Minimum steps to let go: fingers squeezing an object start opening only ~2 steps after the
    # command and then look "settled" while creeping open; a pod in a tight cup needs them clear.
    release_steps: int = 0
    #: Grasp height for other embodiments' grippers, as (embodiment, dz) pairs; others use grasp_dz.
    grasp_dz_for: tuple[tuple[str, float], ...] = ()


PLANS = {
    "pick_cube": TaskPlan("cube_pos", 0.0, 0.16, False, metres_per_action=0.03, close_steps=4),
    "lift": TaskPlan("cube_pos", 0.0, 0.12, False, yaw_period=np.pi / 2, quat_key="cube_quat"),
    "lift_fixed": TaskPlan("cube_pos", 0.0, 0.12, False),  # the hand cannot turn: fingers close across any yaw
    # Can's success region is a whole quarter of the bin and the can is wide: a near-miss must
    # land outside the one (towards the bin's other quarters, which the arm can reach) and
    # close the fingers well clear of the other.
    "can": TaskPlan(
        "Can_pos",
        0.0,
        0.16,
        True,
        place_dz=0.09,
        miss_place=(0.2, 0.26),
        miss_grasp=(0.1, 0.13),
        miss_place_angle=-np.pi / 2,
    ),
    "stack": TaskPlan("cubeA_pos", 0.0, 0.1, True, place_dz=0.05, yaw_period=np.pi / 2, quat_key="cubeA_quat"),
    # The IIWA's Robotiq pads sit well above its eef site: grasp the handle deeper between them.
    "square": TaskPlan(
        "handle_pos",
        0.0,
        0.12,
        True,
        place_dz=0.03,
        yaw_period=2 * np.pi,
        quat_key="SquareNut_quat",
        carry_key="SquareNut_pos",
        grasp_dz_for=(("iiwa", -0.015),),
    ),
    # The cup leaves 5 mm around the pod and the fingers must stay above its rim: grasp the pod
    # at its middle (held higher, it pivots between the pads and wedges tilted on the rim), carry
    # it (not the hand) over the cup with little noise, let go with its bottom 9 mm inside the
    # cup once centred, then push the lid over and down.
    "coffee": TaskPlan(
        "pod_pos",
        0.0,
        0.12,
        True,
        place_dz=0.04,
        carry_key="pod_pos",
        place_noise=0.0012,
        miss_place=(0.085, 0.11),
        miss_place_angle=-np.pi / 2,
        lid=True,
        release_steps=7,
    ),
}

#: Coffee lid push (hinge frame, metres): the fingertips follow an arc of this radius about the
#: hinge, this many radians ahead of the lid, from this start point on the robot's side of the
#: open lid; the eef site is this far above the fingertips.
LID_RADIUS, LID_LEAD, LID_START, FINGER_DEPTH = 0.05, 0.15, np.array([-0.07, 0.0, 0.035]), 0.011
#: Square: the peg's top above its body position, and the gap the nut (centre, 1 cm thick) keeps
#: above it while carried.
PEG_TOP, NUT_CLEARANCE = 0.1, 0.035
#: Square on the IIWA: the hand's position relative to a nut carried turned (its handle to the robot).
HELD_NUT = np.array([-0.06, 0.0, 0.01])
#: The IIWA's last joint turns within +-3.05 rad; a carry turn keeps this far inside it.
WRIST_LIMIT = 2.75


def _yaw_from_quat_xyzw(q: np.ndarray) -> float:
    x, y, z, w = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _wrap(angle: float, period: float) -> float:
    return float((angle + period / 2) % period - period / 2)


def _carry_turn(handle_dir: float, wrist: float) -> float:
    """The hand turn (yaw, radians) that hangs a held nut on the far side of the hand, or else
    sideways (still square with the peg): the shorter one the last wrist joint can make without
    reaching its limit (the joint turns against the hand's yaw). At its limit the arm no longer
    follows the controller and the carry stalls. Turns stay under half a circle: the yaw control
    takes the short way round."""
    for directions in ((np.pi,), (np.pi / 2, -np.pi / 2)):
        turns = [_wrap(h - handle_dir, 2 * np.pi) for h in directions]
        feasible = [t for t in turns if abs(wrist - t) < WRIST_LIMIT and abs(t) < np.pi - 0.1]
        if feasible:
            return min(feasible, key=abs)
    return 0.0


class ScriptedPolicy:
    """Call ``reset(env, rng)`` at the start of each episode, then ``act(env)`` each step."""

    def __init__(self, task: str, kind: str = "expert", action_noise: float = 0.1):
        if kind not in POLICY_KINDS:
            raise GcrError(f"unknown policy kind {kind!r}; choose from {POLICY_KINDS}")
        if kind != "random" and task not in PLANS:
            raise GcrError(f"no scripted expert for task {task!r}; experts exist for {sorted(PLANS)}")
        self.task, self.kind, self.action_noise = task, kind, action_noise
        self.plan = PLANS.get(task)

    # --- episode set-up -------------------------------------------------------------------
    def reset(self, env: GcrEnv, rng: np.random.Generator) -> None:
        self.rng = rng
        self.dim = env.action_space.shape[0]
        self.rotation = env.task.rotation
        self.embodiment = env.config.embodiment
        self.grasp_dz = dict(self.plan.grasp_dz_for).get(self.embodiment, self.plan.grasp_dz) if self.plan else 0.0
        self.phase = "approach"
        self.phase_t = 0
        self.pause = 0
        self.prev = np.zeros(self.dim)
        self.speed = rng.uniform(0.55, 1.0)
        self.hover = rng.uniform(0.05, 0.09)
        self.grasp_offset = np.array([*rng.normal(0.0, 0.003, 2), rng.uniform(-0.004, 0.004)])
        self.lift_extra = rng.uniform(0.0, 0.05)
        self.place_offset = np.array([*rng.normal(0.0, self.plan.place_noise, 2), 0.0])
        self.miss = None
        self.mode = None
        self.lid_phi = 0.0
        if self.kind == "near_miss":
            if self.plan.lid:
                # Coffee's two near-misses: the pod beside the cup under a closed lid, or in the cup
                # with the lid left open.
                self.mode = "lid_open" if rng.random() < 0.5 else "miss_place"
            else:
                self.mode = "miss_grasp" if (not self.plan.place or rng.random() < 0.5) else "miss_place"
            angle = rng.uniform(0, 2 * np.pi)
            if self.mode == "miss_place" and self.plan.miss_place_angle is not None:
                angle = self.plan.miss_place_angle + rng.uniform(-0.3, 0.3)
            span = self.plan.miss_grasp if self.mode == "miss_grasp" else self.plan.miss_place
            dist = rng.uniform(*span)
            self.miss = dist * np.array([np.cos(angle), np.sin(angle), 0.0])
        self.grasp_pos = None
        self.reach_shift = np.zeros(3)
        # Square on the IIWA turns the nut to the far side for the carry (see _nut_carry); the
        # panda keeps the behaviour its table row measured.
        self.turn_carry = self.task == "square" and self.embodiment != "panda"
        self.carry_yaw = self.lower_offset = self._last_nut = None
        self.descending = False
        if self.turn_carry:  # the nut's hole leaves under 7 mm around the peg
            self.place_offset[:2] = rng.normal(0.0, 0.001, 2)
        self._succeeded = False
        self._last_fingers = None

    # --- helpers --------------------------------------------------------------------------
    def _goto(self, state, target: np.ndarray, gripper: float, yaw_target: float | None = None) -> np.ndarray:
        a = np.zeros(self.dim)
        delta = (target - state["eef_pos"]) / self.plan.metres_per_action
        peak = np.max(np.abs(delta))
        if peak > self.speed:
            delta *= self.speed / peak
        a[:3] = delta
        if yaw_target is not None and self.rotation in ("yaw", "free"):
            err = _wrap(yaw_target - float(state["eef_yaw"][0]), self.plan.yaw_period)
            yaw_a = np.clip(err / 0.5, -0.6, 0.6)
            a[3 if self.rotation == "yaw" else 5] = yaw_a
        a[-1] = gripper
        return a

    def _object_yaw(self, state) -> float | None:
        if not self.plan.yaw_period or not self.plan.quat_key or "eef_yaw" not in state:
            return None
        yaw = _yaw_from_quat_xyzw(state[self.plan.quat_key])
        if self.task == "square":
            # The handle sits along the nut's local x axis; fingers close across it.
            yaw = yaw + np.pi / 2
            # Choose the equivalent grasp yaw nearest the current hand yaw (fingers are symmetric).
            cur = float(state["eef_yaw"][0])
            yaw = cur + _wrap(yaw - cur, np.pi)
            return yaw
        return yaw

    def _pick_again(self, s) -> np.ndarray:
        """Start over from the approach (the object is not where the plan needs it), hand open and rising."""
        self.grasp_pos, self.reach_shift = None, np.zeros(3)
        self._next("approach", pause=False)
        return self._goto(s, s["eef_pos"] + np.array([0.0, 0.0, 0.03]), -1.0)

    def _nut_carry(self, s, top_z: float) -> np.ndarray:
        """Square on the IIWA: carry the nut over the peg and lower it on.

        The Robotiq fingers hold the handle loosely: the nut hangs 5 cm off the hand, swings and
        slips, and its hole leaves under 7 mm around the peg.
        - Hung on the robot's side, the nut makes the hand reach past the peg, where it stalls, so
          the hand turns once (see _carry_turn) to hang it on the far side, or sideways; either
          squares it with the peg. The target is fixed: chasing the handle's yaw while the nut
          slips turns the hand without end.
        - The carry clears the peg's top. Descent starts only with the nut (not the hand) still,
          on the peg's axis and square with it, and slows near the top; a nut caught on the top
          is lifted clear and centred again.
        - Lowering follows the nut only within 15 mm of the offset it started with: a caught nut
          no longer follows the hand, and a free offset walks the hand away without end.
        """
        p, eef, closed = self.plan, s["eef_pos"], 1.0
        nut, handle = s["SquareNut_pos"], s["handle_pos"]
        if self.mode == "miss_grasp":  # nothing in the hand: carry where a held nut would hang
            nut, handle_dir = eef - HELD_NUT, np.pi
        elif np.linalg.norm(handle - eef) > 0.05:  # the nut left the hand
            return self._pick_again(s)
        else:
            d = handle[:2] - nut[:2]
            handle_dir = float(np.arctan2(d[1], d[0]))  # nut centre to handle
        hand_yaw = float(s["eef_yaw"][0])
        if self.carry_yaw is None:
            self.carry_yaw = hand_yaw + _carry_turn(handle_dir, float(s["joint_pos"][-1]))
        place = s["place_pos"] + self.place_offset + (self.miss if self.mode == "miss_place" else 0.0)
        offset = eef - nut
        clear_z = place[2] + PEG_TOP + NUT_CLEARANCE + offset[2]  # hand height with the nut above the peg
        off_axis = np.linalg.norm((nut - place)[:2])
        swinging = self._last_nut is not None and np.linalg.norm(nut - self._last_nut) > 0.004
        self._last_nut = nut.copy()
        if self.phase == "carry":
            target = place + offset
            target[2] = max(top_z, clear_z)
            turned = abs(_wrap(self.carry_yaw - hand_yaw, 2 * np.pi)) < 0.1
            ready = off_axis < 0.005 and not swinging and turned and abs(target[2] - eef[2]) < 0.02
            if ready or self.phase_t > 60:
                self.lower_offset, self.descending = offset.copy(), False
                self._next("lower")
            return self._goto(s, target, closed, self.carry_yaw)
        live = self.lower_offset + np.clip(offset - self.lower_offset, -0.015, 0.015)
        target = place + live
        # Square the nut with the peg: its hole fits the peg at any multiple of 90 degrees.
        unsquare = _wrap(np.pi - handle_dir, np.pi / 2)
        yaw = self.carry_yaw + np.clip(_wrap(hand_yaw + unsquare - self.carry_yaw, 2 * np.pi), -0.4, 0.4)
        above_peg = nut[2] > place[2] + PEG_TOP
        squared = abs(unsquare) < 0.15
        caught = above_peg and offset[2] < self.lower_offset[2] - 0.012  # the hand went on down, the nut did not
        if not self.descending:
            self.descending = (off_axis < 0.006 and not swinging and squared) or self.phase_t > 50
        elif caught and self.phase_t <= 50:
            self.descending = False  # resting on the peg's top: lift it clear and centre it again
        if not self.descending:
            target[2] = clear_z
        else:
            target[2] += p.place_dz
            if nut[2] < place[2] + PEG_TOP + 0.04:  # near the peg's top: 1 cm a step, the nut follows
                target[2] = max(target[2], eef[2] - 0.01)
            if abs(target[2] - eef[2]) < 0.01 or self.phase_t > 70:
                self._next("release", pause=False)
        return self._goto(s, target, closed, yaw)

    def _gripper_settled(self, s) -> bool:
        """The fingers stopped moving (closed on the object, or fully open): grasping takes
        several control steps at 5 Hz, and lifting before contact drops the object."""
        fingers = np.asarray(s.get("gripper_qpos", s.get("gripper")), dtype=float)
        moved = np.abs(fingers - self._last_fingers).max() if self._last_fingers is not None else np.inf
        self._last_fingers = fingers
        return (self.phase_t >= self.plan.close_steps and moved < 1e-3) or self.phase_t >= 15

    def _next(self, phase: str, pause: bool = True) -> None:
        self._last_fingers = None
        self.phase, self.phase_t = phase, 0
        if phase == "approach":
            self.carry_yaw = self.lower_offset = self._last_nut = None
        if pause and self.rng.random() < 0.3:
            self.pause = int(self.rng.integers(1, 4))

    @property
    def resting(self) -> int:
        """Steps spent in the final phase (holding the lift, or retreated after a release); -1 before it."""
        return self.phase_t if self.kind != "random" and self.phase in ("hold", "retreat") else -1

    # --- the policy -----------------------------------------------------------------------
    def act(self, env: GcrEnv) -> np.ndarray:
        if self.kind == "random":
            return self._random()
        self._succeeded = env.sim_success()
        a = self._scripted(env.expert_state())
        self.phase_t += 1
        if self.action_noise:
            # Square on the IIWA lowers into a 7 mm gap with the nut swinging: a steadier hand there.
            scale = 0.3 if self.turn_carry and self.phase == "lower" else 1.0
            noise = self.rng.normal(0, self.action_noise, self.dim - 1) * scale
            a[:-1] += noise * (np.abs(a[:-1]) > 0).astype(float)
        return np.clip(a, -1.0, 1.0)

    def _random(self) -> np.ndarray:
        # Smoothed noise wanders around the workspace instead of jittering in place.
        self.prev = 0.8 * self.prev + 0.2 * self.rng.normal(0, 1.5, self.dim)
        a = np.clip(self.prev, -1, 1)
        if self.rng.random() < 0.05:
            self.prev[-1] = -self.prev[-1]
        return a

    def _scripted(self, s) -> np.ndarray:
        p = self.plan
        obj = s[p.object_key]
        eef = s["eef_pos"]
        closed, opened = 1.0, -1.0
        yaw = self._object_yaw(s)
        hold = self.grasp_pos if self.grasp_pos is not None else eef
        if self.pause > 0:
            self.pause -= 1
            # Keep holding whatever is grasped: opening the hand in a pause at the top of the lift
            # dropped the cube right after success (a third of the pick_cube "demos" ended with
            # the cube back on the table, their goal frames looking like near-misses).
            g = closed if self.phase in HOLDING_PHASES else opened
            return self._goto(s, eef, g)
        miss = self.miss if self.mode == "miss_grasp" else np.zeros(3)
        grasp = obj + miss + self.grasp_offset + self.reach_shift + np.array([0, 0, self.grasp_dz])
        if self.phase == "approach":
            target = grasp + np.array([0, 0, self.hover])
            err = target - eef
            yaw_ok = yaw is None or abs(_wrap(yaw - float(s["eef_yaw"][0]), p.yaw_period)) < 0.08
            if np.linalg.norm(err[:2]) < 0.008 and abs(err[2]) < 0.02 and yaw_ok:
                self._next("descend")
            elif self.phase_t > 30 and np.linalg.norm(err[:2]) < 0.03 and yaw_ok:
                # The arm stalls at the edge of its workspace: grasp where it got to (a long handle
                # or a cube still fits between the fingers).
                self.reach_shift = self.reach_shift + np.array([err[0], err[1], 0.0]) * -1.0
                self._next("descend")
            return self._goto(s, target, opened, yaw)
        if self.phase == "descend":
            if np.linalg.norm(grasp - eef) < 0.008 or self.phase_t > 25:
                self._next("close", pause=False)
            return self._goto(s, grasp, opened, yaw)
        if self.phase == "close":
            if self._gripper_settled(s):
                self.grasp_pos = eef.copy()
                self._next("lift", pause=False)
            return self._goto(s, grasp, closed, yaw)
        if self.phase == "lift":
            top = np.array([hold[0], hold[1], hold[2] + p.lift + self.lift_extra])
            # Dropped: the object is beside the hand or fell below it. One gripped above the
            # fingertips (a grasp high on the cube) is still held.
            away = max(np.linalg.norm(obj[:2] - eef[:2]), eef[2] - obj[2])
            dropped = self.mode != "miss_grasp" and away > 0.04 and self.phase_t > 3
            if dropped:  # re-grasp instead of carrying nothing
                self.grasp_pos = None
                self._next("approach", pause=False)
                return self._goto(s, eef + np.array([0, 0, 0.03]), opened)
            if eef[2] > top[2] - 0.015:
                self._next("carry" if p.place else "hold")
            return self._goto(s, top, closed)
        top_z = hold[2] + p.lift + self.lift_extra
        if self.phase in ("carry", "lower"):
            # Bring the object (not the hand) over the target: the grasp point is off its centre.
            carried = s[p.carry_key] if p.carry_key else obj
            if self.turn_carry:
                return self._nut_carry(s, top_z)
            place = s["place_pos"] + self.place_offset + (self.miss if self.mode == "miss_place" else 0.0)
            target = place + (eef - carried)
            if self.phase == "carry":
                target[2] = top_z
                if np.linalg.norm(target[:2] - eef[:2]) < 0.012 or self.phase_t > 40:
                    self._next("lower")
            else:
                target[2] += p.place_dz
                # (A pod let go off the cup's axis tilts and wedges in it: coffee waits until centred.)
                centred = not p.lid or np.linalg.norm((target - eef)[:2]) < 0.003
                if (abs(target[2] - eef[2]) < 0.01 and centred) or self.phase_t > 25:
                    self._next("release", pause=False)
            return self._goto(s, target, closed, yaw)
        if self.phase == "release":
            if self._gripper_settled(s) and self.phase_t >= p.release_steps:
                self.release_pos = eef.copy()
                self._next("clear" if p.lid and self.mode != "lid_open" else "retreat", pause=False)
            return self._goto(s, eef, opened)
        if self.phase in ("clear", "lid_start", "lid_down", "lid_push"):
            return self._lid(s)
        if self.phase == "retreat":
            if self.kind == "expert" and self.phase_t > 8 and not self._succeeded:
                # The object missed its target (a nut resting on the peg's top, a can on the bin
                # rim): pick it up again and retry instead of waiting out the episode. (Coffee:
                # a pod in its cup under a lid still open gets the lid pushed again.)
                if p.lid and s["pod_in_holder"][0] and s["lid_angle"][0] > 0.1:
                    self._next("clear", pause=False)
                else:
                    self.grasp_pos, self.reach_shift = None, np.zeros(3)
                    self._next("approach", pause=False)
            return self._goto(s, self.release_pos + np.array([0, 0, 0.08]), opened)
        # hold: keep the object at the top of the lift
        return self._goto(s, np.array([hold[0], hold[1], top_z]), closed)

    def _lid(self, s) -> np.ndarray:
        """Coffee: lift the hand out of the cup, go round to the robot's side of the open lid, and
        sweep the closed fingers along an arc about the hinge that pushes the lid over and down
        (past vertical its weight closes it; the sweep follows it onto the cup)."""
        eef, hinge, closed = s["eef_pos"], s["hinge_pos"], 1.0
        up = np.array([0.0, 0.0, FINGER_DEPTH])
        safe_z = hinge[2] + 0.14
        if self.phase == "clear":
            if self.kind == "expert" and self.mode is None and not s["pod_in_holder"][0] and self.phase_t > 3:
                return self._pick_again(s)  # the pod missed the cup
            target = np.array([eef[0], eef[1], safe_z])
            if eef[2] > safe_z - 0.02:
                self._next("lid_start")
            # Open until well clear of the pod: closing at once picked a pod still settling up again.
            return self._goto(s, target, closed if eef[2] > hinge[2] + 0.08 else -1.0)
        start = hinge + LID_START + up
        if self.phase == "lid_start":
            target = np.array([start[0], start[1], safe_z])
            if np.linalg.norm((target - eef)[:2]) < 0.01:
                self._next("lid_down")
            return self._goto(s, target, closed)
        if self.phase == "lid_down":
            if np.linalg.norm(start - eef) < 0.01 or self.phase_t > 15:
                self.lid_phi = float(np.arctan2(eef[2] - up[2] - hinge[2], eef[0] - hinge[0]))
                self._next("lid_push", pause=False)
            return self._goto(s, start, closed)
        # lid_push: a target a little inside the lid (it leads the lid, which the arm then pushes)
        lid = float(s["lid_angle"][0])
        self.lid_phi = max(min(self.lid_phi - 0.15, lid - LID_LEAD), -0.25)
        phi = self.lid_phi
        target = hinge + LID_RADIUS * np.array([np.cos(phi), 0.0, np.sin(phi)]) + up
        if phi <= -0.2 and lid < 0.05 and self.phase_t > 3:
            self.release_pos = eef.copy()
            self._next("retreat", pause=False)
        elif self.phase_t > 40:
            self._next("clear", pause=False)
        return self._goto(s, target, closed)
