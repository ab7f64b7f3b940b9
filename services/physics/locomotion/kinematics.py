"""Leg kinematics with Pinocchio, loaded from the same MJCF file MuJoCo simulates.

Everything here is expressed in the trunk frame: the Pinocchio model keeps its free
flyer at the identity, so a foot frame's placement *is* the foot position relative to
the trunk, and its LOCAL_WORLD_ALIGNED Jacobian is the trunk-frame Jacobian of the leg.
Inverse kinematics is damped least squares per leg, warm-started from the previous
solution (targets move a few millimetres per control tick, so two or three iterations
converge to well under a millimetre).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

LEGS = ("FL", "FR", "RL", "RR")
JOINTS = ("hip", "thigh", "calf")

ROBOT_XML = Path(__file__).resolve().parents[3] / "models" / "robots" / "quadruped.xml"


class LegKinematics:
    """Foot positions, Jacobians and IK of the four legs, in the trunk frame."""

    def __init__(self, robot_xml: str | Path = ROBOT_XML):
        self.model = pin.buildModelFromMJCF(str(robot_xml))
        self.data = self.model.createData()
        self.q = pin.neutral(self.model)  # free flyer at identity, joints at 0
        self.foot_frames = [self.model.getFrameId(f"{leg}_foot") for leg in LEGS]
        # Velocity columns and configuration slots of each leg's three joints, by name.
        self.v_idx = np.zeros((4, 3), dtype=int)
        self.q_idx = np.zeros((4, 3), dtype=int)
        for i, leg in enumerate(LEGS):
            for j, joint in enumerate(JOINTS):
                jid = self.model.getJointId(f"{leg}_{joint}_joint")
                if jid >= self.model.njoints:
                    raise ValueError(f"{robot_xml}: no joint {leg}_{joint}_joint")
                self.v_idx[i, j] = self.model.joints[jid].idx_v
                self.q_idx[i, j] = self.model.joints[jid].idx_q
        self.lower = self.model.lowerPositionLimit[self.q_idx]
        self.upper = self.model.upperPositionLimit[self.q_idx]
        self.total_mass = float(sum(inertia.mass for inertia in self.model.inertias))

    def _set(self, joints: np.ndarray) -> None:
        self.q[self.q_idx.ravel()] = joints.ravel()
        pin.computeJointJacobians(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)

    def feet(self, joints: np.ndarray) -> np.ndarray:
        """Foot centres (4 x 3, trunk frame) for joint angles (4 x 3)."""
        self._set(joints)
        return np.array([self.data.oMf[f].translation for f in self.foot_frames])

    def jacobians(self) -> np.ndarray:
        """Per-leg 3x3 trunk-frame foot Jacobians at the configuration last set."""
        out = np.empty((4, 3, 3))
        for i, f in enumerate(self.foot_frames):
            jac = pin.getFrameJacobian(self.model, self.data, f, pin.LOCAL_WORLD_ALIGNED)
            out[i] = jac[:3, self.v_idx[i]]
        return out

    def solve(self, targets: np.ndarray, guess: np.ndarray, iterations: int = 3,
              damping: float = 1e-4, tol: float = 2e-4):
        """IK for all legs: joint angles (4 x 3) putting the feet at `targets` (4 x 3).

        Returns (joints, jacobians at the solution, worst residual in metres).
        Targets out of reach give the closest reachable pose (damped, clamped to limits).
        The four legs are independent 3x3 problems, solved together (batched).
        """
        q = np.minimum(np.maximum(guess, self.lower), self.upper)
        eye = damping * np.eye(3)
        for k in range(iterations + 1):
            err = targets - self.feet(q)
            jac = self.jacobians()
            worst = float(np.abs(err).max())
            if worst < tol or k == iterations:
                break
            jjt = jac @ jac.transpose(0, 2, 1) + eye
            dq = (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, err[:, :, None]))[:, :, 0]
            q = np.minimum(np.maximum(q + np.minimum(np.maximum(dq, -0.4), 0.4), self.lower), self.upper)
        return q, jac, worst
