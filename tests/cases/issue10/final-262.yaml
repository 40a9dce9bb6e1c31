duration_s: 58.1
formation:
- shape:
    triangle:
      l2_m: 1.86
      l3_m: 0.95
      theta_f_deg: 89.0
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 3.0
      kind: gerono
      laps: 0.5
      speed_mps: 0.31
  - line:
      duration_s: 23.5
      speed_mps: 0.31
  start:
    heading_deg: 0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.0
    y_m: 0.0
    yaw_deg: 0.0
- name: r2
  start:
    x_m: -1.948
    y_m: 1.883
    yaw_deg: -115.0
- name: r3
  start:
    x_m: 0.302
    y_m: -0.666
    yaw_deg: -47.0
