duration_s: 42.1
formation:
- shape:
    wedge:
      opening_deg: 83.0
      spacing_m: 1.47
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: cw
      radius_m: 2.0
      speed_mps: 0.33
      turns: 0.6
  - line:
      duration_s: 15.3
      speed_mps: 0.33
  start:
    heading_deg: -1.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.94
    y_m: 0.0
    yaw_deg: 108.0
- name: r2
  start:
    x_m: -1.581
    y_m: 0.658
    yaw_deg: 129.0
- name: r3
  start:
    x_m: 0.001
    y_m: -0.896
    yaw_deg: 144.0
- name: r4
  start:
    x_m: -2.71
    y_m: 1.384
    yaw_deg: -67.0
- name: r5
  start:
    x_m: -2.905
    y_m: -1.898
    yaw_deg: -180.0
- name: r6
  start:
    x_m: -2.161
    y_m: 2.979
    yaw_deg: -27.0
- name: r7
  start:
    x_m: -3.642
    y_m: -3.344
    yaw_deg: -112.0
