duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 42.0
      spacing_m: 1.24
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 23.3
      speed_mps: 0.33
  - lemniscate:
      half_width_m: 4.77
      kind: bernoulli
      laps: 0.5
      speed_mps: 0.33
  start:
    heading_deg: 13.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.48
    y_m: 0.0
    yaw_deg: -160.0
- name: r2
  start:
    x_m: -0.087
    y_m: 1.803
    yaw_deg: -159.0
- name: r3
  start:
    x_m: 1.244
    y_m: -1.053
    yaw_deg: 37.0
- name: r4
  start:
    x_m: -1.336
    y_m: 0.345
    yaw_deg: -0.0
- name: r5
  start:
    x_m: -1.306
    y_m: -1.387
    yaw_deg: 0.0
- name: r6
  start:
    x_m: -2.984
    y_m: 0.518
    yaw_deg: 164.0
