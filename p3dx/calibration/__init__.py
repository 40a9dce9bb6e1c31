"""Identifying the paper's theta1..theta6 on a robot: the pure parts of ``p3dx calibrate``.

Pieces, in the order a calibration uses them (none opens a port or reads a clock), one module
each: `plan` (area and excitation), `ramps` (the firmware's shaped setpoint and the plant),
`runner`, `recording` (log input), `fit`, `validation`, `report`:

* **Area and plan.** `Area` is the free rectangle the user gives (the robot starts at its
  centre facing +x along the width). `plan_excitation` builds the excitation of eq. (1): steps
  and a sweep of ``uc`` driving back and forth, steps and a sweep of ``wc`` turning in place,
  held circles forward and backward, left and right (turning while driving: theta3 and,
  above all, theta5, whose effect is ~0.3 % of the w row), random steps of both, and a
  held-out validation block. Each segment is simulated with the model, from rest at its start
  pose, through the firmware's acceleration ramps, at the nominal theta and at livelier and
  wider-turning robots (20 % off); a segment whose path would leave the area is scaled down
  until it fits. Wheel speeds stay within the robot's speed limit.
* **Runner.** `ExcitationRunner` turns SIPs into commands: before every segment it brings the
  robot to the segment's start pose with a small odometry controller (`Recentre`) and waits
  until it is at rest, then plays the segment open loop. Before the first circles it fits a
  preliminary theta to what it has seen (`preliminary_theta`) and plans the circles for that
  robot (`replan_circles`). It raises `SafetyError` if the robot's footprint leaves the area
  or a return takes too long. It records `Marker`s (the SIP number at which each phase began)
  so that a log says which data were held out.
* **Recording.** `Recording` is what the fit needs from a run: SIP states (arrival time,
  sequence number, odometry, velocities) and every command the client *sent*, decoded from the
  raw bytes with ``p3dx.protocol.Decoder("client")``. `RecordingBuilder` makes one from bytes
  and states (lock-step runs); `recording_from_log` from an MCAP log of `p3dx.driver.Robot`.
* **Fit.** `calibrate` reconstructs what actually drives the plant, the firmware's shaped
  setpoint: each VEL/RVEL (already quantised to 1 mm/s and 1 deg/s by the driver) sets a
  target, and the setpoint ramps toward it at the working acceleration or deceleration (the
  SETA/SETRA values sent, else the CONFIG packet's). The ramp is continuous, so over a SIP
  interval the input is not constant; for a first-order row the exact zero-order-hold
  equivalent is the interval's setpoint weighted by the kernel ``exp(-(t_k+1 - t)/tau)``, which
  depends on the unknown time constant, so the kernel is iterated with the fitted theta (it
  converges in two or three rounds). Those inputs go to `p3dx.control.model.fit_theta`
  (output-error least squares on the u and w rows, De la Cruz and Carelli's identification of
  eq. 1). The SIP measurement times are regularised from the sequence numbers; the delay
  between a command's write and its effect relative to the SIP grid (link transit both ways) is
  either given or found by minimising the residual.
* **Validation.** On the held-out block the fitted model is simulated from the commands alone
  (free run, from the measured velocities at the block's start) and compared with the measured
  velocities: R² and RMS per row.

Units: SI (m, s, rad). Poses are the axle centre in the odometry frame, which starts at (0, 0, 0).
"""


from p3dx.calibration.errors import CalibrationError, SafetyError
from p3dx.calibration.fit import Calibration, calibrate
from p3dx.calibration.plan import (
                                   Area,
                                   CircleDesign,
                                   Plan,
                                   Segment,
                                   circle_segment,
                                   nominal_segments,
                                   parse_space,
                                   plan_excitation,
                                   predict_path,
                                   preliminary_theta,
                                   replan_circles,
                                   swept_radius,
)
from p3dx.calibration.ramps import (
                                   RampLimits,
                                   Shaped,
                                   effective_inputs,
                                   shaped_setpoints,
                                   simulate_velocities,
)
from p3dx.calibration.recording import (
                                   MARKER_TOPIC,
                                   Marker,
                                   Recording,
                                   RecordingBuilder,
                                   recording_from_log,
)
from p3dx.calibration.report import calibrated_params, format_report, theta_errors, yaml_comment
from p3dx.calibration.runner import ExcitationRunner, Recentre
from p3dx.calibration.validation import Validation, trust_problems

__all__ = [
    "MARKER_TOPIC",
    "Area",
    "Calibration",
    "CalibrationError",
    "ExcitationRunner",
    "Marker",
    "Plan",
    "RampLimits",
    "Recentre",
    "Recording",
    "RecordingBuilder",
    "SafetyError",
    "Segment",
    "Shaped",
    "Validation",
    "CircleDesign",
    "calibrate",
    "calibrated_params",
    "effective_inputs",
    "circle_segment",
    "format_report",
    "parse_space",
    "plan_excitation",
    "predict_path",
    "preliminary_theta",
    "recording_from_log",
    "replan_circles",
    "shaped_setpoints",
    "simulate_velocities",
    "nominal_segments",
    "swept_radius",
    "theta_errors",
    "trust_problems",
    "yaml_comment",
]
