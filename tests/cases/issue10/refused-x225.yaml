duration_s: 33.7
formation:
- shape:
    line_abreast:
      spacing_m: 1.5
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: ccw
      radius_m: 1.5
      speed_mps: 0.33
      turns: 0.57
  - hold:
      duration_s: 11.4
  - line:
      duration_s: 6.0
      speed_mps: 0.33
  start:
    heading_deg: 66.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.853
    y_m: -0.981
    yaw_deg: 0.0
- name: r2
  start:
    x_m: 0.019
    y_m: 0.562
    yaw_deg: -109.0
- name: r3
  start:
    x_m: 2.17
    y_m: -0.61
    yaw_deg: -180.0
- name: r4
  start:
    x_m: -3.949
    y_m: -0.713
    yaw_deg: -62.0
- name: r5
  start:
    x_m: 3.341
    y_m: -1.22
    yaw_deg: 0.0
- name: r6
  start:
    x_m: -3.151
    y_m: 1.83
    yaw_deg: -124.0
