r"""Moving sideways: the CMD against the two-wheeled inverted pendulum (the paper's introduction).

The introduction motivates the Collinear Mecanum Drive by what a two-wheeled inverted pendulum
(TWIP) cannot do: move along its wheel axis. :func:`sideways_comparison` measures it on the two
nonlinear plants with their dual-mode MPCs: the CMD gets one step ``r_x = d`` along its wheel
axis; the TWIP (``x`` is uncontrollable about ``phi = 0``, :mod:`cmdlib.model.twip`) turns on the
spot to ``phi = -pi/2``, drives ``d`` forward and turns back, each leg given when the previous
one has settled (position within :data:`SIDEWAYS` ``position_tol``, heading within
``heading_tol``, to the end of the leg's run). Each TWIP leg runs in the frame of its target pose
(the plant is invariant to a rotation and translation of the world frame), so the controller's
linearisation about ``phi = 0`` is exact where the leg settles. Chapter: ``07_navigation``.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from cmdlib.closedloop import constant_reference, simulate
from cmdlib.controller import DualModeMPC, design_controller, paper_settings, twip_settings
from cmdlib.controller.heading import rotation
from cmdlib.model import N_X, TWIP_MODEL

from .experiment import settling_time

__all__ = ["SIDEWAYS", "SidewaysRun", "path_length", "sideways_comparison"]

#: The manoeuvre: distance along the wheel axis (m), settling tolerances (m, rad), run length of
#: one leg (s; a leg that has not settled by then is an error).
SIDEWAYS = MappingProxyType({"distance": 0.5, "position_tol": 0.005, "heading_tol": 0.01,
                             "leg_duration": 8.0})


@dataclass(frozen=True, eq=False)
class SidewaysRun:
    """One robot's sideways manoeuvre in the world frame (the legs concatenated)."""

    robot: str                 # "CMD" or "TWIP"
    manoeuvre: str             # what it was asked to do
    t: np.ndarray              # (N,) from the first step, s
    pose: np.ndarray           # (N, 3) world (x, y, phi) of the wheel-axle centre
    u: np.ndarray              # (N, n_u) applied wheel torques, N m
    torque_limit: float        # the controller's hard limit, N m
    input_violation: float     # largest excess of the controller's input over it before the safety clip, N m
    leg_times: tuple           # settling time of each leg, s

    @property
    def time(self) -> float:
        """Time until the last step has settled, s."""
        return float(sum(self.leg_times))

    @property
    def path_length(self) -> float:
        """Length of the path of the wheel-axle centre, m (:func:`path_length`)."""
        return path_length(self.pose)

    @property
    def heading_turned(self) -> float:
        """Total heading turned through, ``sum |phi_{k+1} - phi_k|``, rad."""
        return float(np.sum(np.abs(np.diff(self.pose[:, 2]))))

    @property
    def max_abs_input(self) -> float:
        """Largest applied wheel torque, N m."""
        return float(np.max(np.abs(self.u)))

    def row(self) -> dict:
        """The run as a table row (:func:`cmdlib.report.markdown_table`)."""
        return {"robot": self.robot, "manoeuvre": self.manoeuvre, "time (s)": self.time,
                "path length (m)": self.path_length, "heading turned (rad)": self.heading_turned,
                "max |tau| (N m)": self.max_abs_input, "excess before the clip (N m)": self.input_violation,
                "legs": len(self.leg_times)}


def path_length(pose: Any) -> float:
    """Length of the polyline through the sampled positions ``pose[:, :2]``, m."""
    p = np.asarray(pose, dtype=float)[:, :2]
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


def _to_frame(x: np.ndarray, origin: np.ndarray, psi: float) -> np.ndarray:
    """A state with its pose in the frame at ``origin`` turned by ``psi`` (velocities are body-frame)."""
    x = x.copy()
    x[:2] = rotation(psi).T @ (x[:2] - origin)
    x[2] -= psi
    return x


def _to_world(pose: np.ndarray, origin: np.ndarray, psi: float) -> np.ndarray:
    """Poses ``(N, 3)`` of a frame at ``origin`` turned by ``psi`` in the world frame."""
    out = pose.copy()
    out[:, :2] = origin + pose[:, :2] @ rotation(psi).T
    out[:, 2] += psi
    return out


def _leg(controller, x0_world: np.ndarray, target_world: np.ndarray, origin: np.ndarray, psi: float,
         duration: float, name: str):
    """Run one leg towards ``target_world`` in the frame ``(origin, psi)``, cut at its settling instant:
    ``(settling time, world poses, inputs, pre-clip excesses, world state at the cut)``; RuntimeError if
    it does not settle."""
    target = _to_frame(np.concatenate([target_world, np.zeros(x0_world.size - 3)]), origin, psi)[:3]
    res = simulate(controller, _to_frame(x0_world, origin, psi), constant_reference(target), duration, name=name)
    pose_world = _to_world(np.asarray(res.x[:, :3]), origin, psi)
    e = pose_world - target_world
    t_s = settling_time(res.t, (np.hypot(e[:, 0], e[:, 1]) <= SIDEWAYS["position_tol"])
                        & (np.abs(e[:, 2]) <= SIDEWAYS["heading_tol"]))
    if t_s is None or res.fell:
        raise RuntimeError(f"{name}: the leg to {np.round(target_world, 4).tolist()} did not settle within "
                           f"{duration:g} s (fell: {res.fell})")
    k = int(np.flatnonzero(np.isclose(res.t, t_s))[0])
    x_cut = np.array(res.x[k], dtype=float)
    x_cut[:3] = pose_world[k]
    return t_s, pose_world[:k + 1], np.asarray(res.u[:k + 1]), np.asarray(res.excess[:k + 1]), x_cut


def _manoeuvre(robot: str, manoeuvre: str, design, n_x: int, targets: list, frames: list,
               duration: float) -> SidewaysRun:
    """The legs to ``targets`` (world poses), each run in its frame ``(origin, psi)``, concatenated."""
    controller = DualModeMPC(design)
    x = np.zeros(n_x)
    legs = []
    for i, (target, (origin, psi)) in enumerate(zip(targets, frames)):
        t_s, pose, u, e, x = _leg(controller, x, target, origin, psi, duration, f"{robot} sideways leg {i + 1}")
        keep = slice(None) if i == len(targets) - 1 else slice(None, -1)   # the next leg starts at the cut
        legs.append((pose[keep], u[keep], e[keep], t_s))
    poses, inputs, excess, times = zip(*legs)
    pose = np.vstack(poses)
    return SidewaysRun(robot, manoeuvre, np.round(np.arange(len(pose)) * design.settings.Ts, 12), pose,
                       np.vstack(inputs), float(design.settings.limits.torque),
                       float(np.max(np.concatenate(excess))), tuple(times))


def sideways_comparison(distance: float = SIDEWAYS["distance"], *, cmd_design=None, twip_design=None,
                        duration: float = SIDEWAYS["leg_duration"]) -> tuple[SidewaysRun, SidewaysRun]:
    """The CMD and the TWIP move ``distance`` (m) along the world ``x``, the wheel axis at the start.

    The CMD with one step ``r = (distance, 0, 0)``; the TWIP turns to ``-pi/2``, drives and turns
    back (module docstring). Each leg runs for ``duration`` (s) and must settle in it.  The designs
    default to ``design_controller(paper_settings())`` and ``design_controller(twip_settings(), TWIP_MODEL)``.
    Returns the CMD's run (one leg) and the TWIP's (three legs); :meth:`SidewaysRun.row` are table rows.
    """
    cmd_design = design_controller(paper_settings()) if cmd_design is None else cmd_design
    twip_design = design_controller(twip_settings(), TWIP_MODEL) if twip_design is None else twip_design
    d, turn = float(distance), -np.pi / 2
    cmd = _manoeuvre("CMD", f"one step r_x = {distance:g} m", cmd_design, N_X, [np.array([d, 0.0, 0.0])],
                     [(np.zeros(2), 0.0)], duration)
    targets = [np.array([0.0, 0.0, turn]), np.array([d, 0.0, turn]), np.array([d, 0.0, 0.0])]
    twip = _manoeuvre("TWIP", f"turn to {turn:.4g} rad, drive {distance:g} m, turn back", twip_design,
                      len(TWIP_MODEL.state_names), targets, [(t[:2], float(t[2])) for t in targets], duration)
    return cmd, twip
