duration_s: 31.2
formation:
- shape:
    column:
      spacing_m: 1.13
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 22.6
      speed_mps: 0.31
  - line:
      duration_s: 7.7
      speed_mps: 0.31
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -0.803
    y_m: -1.337
    yaw_deg: -0.0
- name: r2
  start:
    x_m: -1.053
    y_m: 1.097
    yaw_deg: 33.0
- name: r3
  start:
    x_m: -1.784
    y_m: 0.428
    yaw_deg: -99.0
- name: r4
  start:
    x_m: -2.066
    y_m: -0.704
    yaw_deg: -34.0
- name: r5
  start:
    x_m: -2.44
    y_m: 0.0
    yaw_deg: -0.0
- name: r6
  start:
    x_m: -3.991
    y_m: 0.058
    yaw_deg: 0.0
