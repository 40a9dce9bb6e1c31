duration_s: 38.7
formation:
- shape:
    line_abreast:
      spacing_m: 1.37
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: cw
      radius_m: 3.17
      speed_mps: 0.41
      turns: 0.56
  - hold:
      duration_s: 8.5
  start:
    heading_deg: -122.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.46
    y_m: -0.0
    yaw_deg: -130.0
- name: r2
  start:
    x_m: 1.366
    y_m: 1.605
    yaw_deg: -149.0
- name: r3
  start:
    x_m: -0.152
    y_m: 0.744
    yaw_deg: 0.0
- name: r4
  start:
    x_m: 1.244
    y_m: -0.803
    yaw_deg: 139.0
