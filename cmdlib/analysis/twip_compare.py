r"""Moving sideways: the CMD against the two-wheeled inverted pendulum (the paper's introduction).

The introduction motivates the Collinear Mecanum Drive by what a two-wheeled inverted pendulum
(TWIP) cannot do: move along its wheel axis.  :func:`sideways_comparison` measures it on the
two nonlinear plants with their dual-mode MPCs of Section III:

* the **CMD** (:data:`cmdlib.model.TABLE_I_MODEL`, :func:`cmdlib.controller.paper_settings`)
  gets one step reference ``r_x = d`` (its wheel axis ``b_x`` is the world ``x`` at
  ``phi = 0``) and drives there directly;
* the **TWIP** (:data:`cmdlib.model.TWIP_MODEL`, :func:`cmdlib.controller.twip_settings`) cannot
  (``x`` is uncontrollable about ``phi = 0``, :mod:`cmdlib.model.twip`): it turns on the spot to
  ``phi = -pi/2`` (its forward direction ``(-sin phi, cos phi)`` is then ``+x``), drives ``d``
  forward and turns back to ``phi = 0``: a piecewise-constant reference of three steps, each
  given when the previous has settled (:func:`settling_time`).

The TWIP's linear controller is designed about ``phi = 0``; each leg runs it in the frame of
that leg's target pose (origin at the target position, turned by the target heading), so each
leg regulates to the origin of its frame and the controller's linearisation is exact where the
leg settles.  This is exact for the plant, which is invariant to a rotation and translation of
the world frame (the position enters (11) only through the kinematics ``x' = -sin(phi) v``,
``y' = cos(phi) v``).  A leg's state is mapped into its frame, simulated with
:func:`cmdlib.closedloop.simulate`, cut at its settling instant and mapped back.  (With the
frame of the leg's *start* instead, the turn back ends 90 degrees away from the frame's
heading, where the linear model cannot move the robot along the frame's forward axis, and
settles several times slower.)

Reported for each robot (:class:`SidewaysRun`): the time until the last step has settled, the
path length of the wheel-axle centre and the heading turned through.  Settled means: the
position within :data:`SIDEWAYS` ``["position_tol"]`` of the target and the heading within
``["heading_tol"]``, at that sample and at every later one of the leg's run.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from cmdlib.closedloop import constant_reference, simulate
from cmdlib.controller import DualModeMPC, design_controller, paper_settings, twip_settings
from cmdlib.controller.heading import rotation
from cmdlib.model import TWIP_MODEL

__all__ = ["SIDEWAYS", "SidewaysRun", "settling_time", "path_length", "cmd_sideways", "twip_sideways",
           "sideways_comparison", "sideways_rows"]

#: The manoeuvre: distance along the wheel axis (m), settling tolerances (m, rad), run length of
#: one leg (s; a leg that has not settled by then is an error).
SIDEWAYS = MappingProxyType({"distance": 0.5, "position_tol": 0.005, "heading_tol": 0.01,
                             "leg_duration": 8.0})


@dataclass(frozen=True, eq=False)
class SidewaysRun:
    """One robot's sideways manoeuvre in the world frame.

    Attributes
    ----------
    robot : str
        ``"CMD"`` or ``"TWIP"``.
    manoeuvre : str
        What it was asked to do.
    t : (N,) ndarray
        Time from the first step, s (concatenated legs).
    pose : (N, 3) ndarray
        World ``(x, y, phi)`` of the wheel-axle centre.
    u : (N, n_u) ndarray
        Applied wheel torques, N m.
    torque_limit : float
        The controller's hard torque limit, N m.
    leg_times : tuple of float
        Settling time of each leg, s (one leg for the CMD).
    fell : bool
        A leg's run reported a fall.
    """

    robot: str
    manoeuvre: str
    t: np.ndarray
    pose: np.ndarray
    u: np.ndarray
    torque_limit: float
    leg_times: tuple
    fell: bool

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

    @property
    def final_pose(self) -> np.ndarray:
        """The pose at the end of the manoeuvre (the last leg's settling instant)."""
        return self.pose[-1].copy()

    def row(self) -> dict:
        """The run as a table row (:func:`cmdlib.report.markdown_table`)."""
        return {"robot": self.robot, "manoeuvre": self.manoeuvre, "time (s)": self.time,
                "path length (m)": self.path_length, "heading turned (rad)": self.heading_turned,
                "max |tau| (N m)": self.max_abs_input, "legs": len(self.leg_times)}


def settling_time(t: Any, pose: Any, target: Any, *, position_tol: float = SIDEWAYS["position_tol"],
                  heading_tol: float = SIDEWAYS["heading_tol"]) -> float | None:
    """First instant from which the pose stays within the tolerances of ``target`` to the end.

    Parameters
    ----------
    t : (N,) array_like
    pose : (N, 3) array_like
        ``(x, y, phi)`` per instant.
    target : (3,) array_like
    position_tol, heading_tol : float
        m and rad.

    Returns
    -------
    float or None
        ``None`` if the last instant is not within the tolerances.
    """
    t, pose, target = (np.asarray(a, dtype=float) for a in (t, pose, target))
    inside = ((np.hypot(*(pose[:, :2] - target[:2]).T) <= position_tol)
              & (np.abs(pose[:, 2] - target[2]) <= heading_tol))
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0 if outside.size == 0 else outside[-1] + 1])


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
    """Run one leg towards ``target_world`` in the frame ``(origin, psi)``; cut at its settling instant.

    Returns ``(settling time, world poses, inputs, world state at the cut, fell)``.
    """
    target = _to_frame(np.concatenate([target_world, np.zeros(x0_world.size - 3)]), origin, psi)[:3]
    res = simulate(controller, _to_frame(x0_world, origin, psi), constant_reference(target), duration, name=name)
    pose_world = _to_world(np.asarray(res.x[:, :3]), origin, psi)
    t_s = settling_time(res.t, pose_world, target_world)
    if t_s is None or res.fell:
        raise RuntimeError(f"{name}: the leg to {np.round(target_world, 4).tolist()} did not settle within "
                           f"{duration:g} s (fell: {res.fell})")
    k = int(np.flatnonzero(np.isclose(res.t, t_s))[0])
    x_cut = np.array(res.x[k], dtype=float)
    x_cut[:3] = pose_world[k]
    return t_s, pose_world[:k + 1], np.asarray(res.u[:k + 1]), x_cut, res.fell


def cmd_sideways(distance: float = SIDEWAYS["distance"], *, design=None,
                 duration: float = SIDEWAYS["leg_duration"]) -> SidewaysRun:
    """The CMD moves ``distance`` along its wheel axis with one step reference ``r = (distance, 0, 0)``.

    Parameters
    ----------
    distance : float
        m.
    design : ControllerDesign, optional
        Default ``design_controller(paper_settings())``.
    duration : float
        Length of the run, s.

    Returns
    -------
    SidewaysRun
    """
    design = design_controller(paper_settings()) if design is None else design
    target = np.array([float(distance), 0.0, 0.0])
    t_s, pose, u, _, fell = _leg(DualModeMPC(design), np.zeros(design.A.shape[0]), target, np.zeros(2), 0.0,
                                 duration, "cmd-sideways")
    return SidewaysRun("CMD", f"one step r_x = {distance:g} m", np.round(np.arange(len(pose)) * design.settings.Ts, 12),
                       pose, u, float(design.settings.limits.torque), (t_s,), fell)


def twip_sideways(distance: float = SIDEWAYS["distance"], *, design=None,
                  duration: float = SIDEWAYS["leg_duration"]) -> SidewaysRun:
    """The TWIP moves ``distance`` sideways: turn to ``-pi/2``, drive ``distance``, turn back (module docstring).

    Parameters
    ----------
    distance : float
        m, along the world ``x`` (the wheel axis at the start).
    design : ControllerDesign, optional
        Default ``design_controller(twip_settings(), TWIP_MODEL)``.
    duration : float
        Length of each leg's run, s.

    Returns
    -------
    SidewaysRun
        Three legs.
    """
    design = design_controller(twip_settings(), TWIP_MODEL) if design is None else design
    controller = DualModeMPC(design)
    turn = -np.pi / 2
    targets = [np.array([0.0, 0.0, turn]), np.array([float(distance), 0.0, turn]), np.array([float(distance), 0.0, 0.0])]
    x = np.zeros(len(TWIP_MODEL.state_names))
    poses, inputs, times, fell = [], [], [], False
    for i, target in enumerate(targets):
        t_s, pose, u, x, leg_fell = _leg(controller, x, target, target[:2], float(target[2]), duration,
                                         f"twip-sideways-leg{i + 1}")
        keep = slice(None) if i == len(targets) - 1 else slice(None, -1)   # the next leg starts at the cut
        poses.append(pose[keep])
        inputs.append(u[keep])
        times.append(t_s)
        fell = fell or leg_fell
    pose = np.vstack(poses)
    return SidewaysRun("TWIP", f"turn to {turn:.4g} rad, drive {distance:g} m, turn back",
                       np.round(np.arange(len(pose)) * design.settings.Ts, 12), pose, np.vstack(inputs),
                       float(design.settings.limits.torque), tuple(times), fell)


def sideways_comparison(distance: float = SIDEWAYS["distance"], *, cmd_design=None,
                        twip_design=None) -> tuple[SidewaysRun, SidewaysRun]:
    """:func:`cmd_sideways` and :func:`twip_sideways` for the same distance: ``(cmd, twip)``."""
    return cmd_sideways(distance, design=cmd_design), twip_sideways(distance, design=twip_design)


def sideways_rows(runs) -> list[dict]:
    """Table rows of :meth:`SidewaysRun.row` for the runs of :func:`sideways_comparison`."""
    return [run.row() for run in runs]
