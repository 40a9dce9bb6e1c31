name: t02
duration_s: 50
t0_s: 0.2
robots:
  - {name: r1, start: {x_m: 0.0, y_m: 0.0, yaw_deg: 0}}
  - {name: r2, start: {x_m: -0.8, y_m: 0.5, yaw_deg: 0}}
  - {name: r3, start: {x_m: -0.8, y_m: -0.5, yaw_deg: 0}}
reference:
  start: {x_m: 0.0, y_m: 0.0, heading_deg: 0}
  segments:
    - line: {speed_mps: 0.45, duration_s: 20}
    - hold: {duration_s: 25, heading_deg: 135}
formation:
  - t_s: 0
    shape: {triangle: {l2_m: 0.8, l3_m: 0.8, theta_f_deg: 60}}
