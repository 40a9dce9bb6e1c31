duration_s: 39.7
formation:
- shape:
    wedge:
      opening_deg: 80.0
      spacing_m: 1.33
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: ccw
      radius_m: 1.9
      speed_mps: 0.43
      turns: 0.586
  - line:
      duration_s: 18.0
      speed_mps: 0.43
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 2.13
    y_m: 0.0
    yaw_deg: 6.0
- name: r2
  start:
    x_m: -3.37
    y_m: 0.649
    yaw_deg: 104.0
- name: r3
  start:
    x_m: 0.981
    y_m: -0.855
    yaw_deg: -0.0
- name: r4
  start:
    x_m: -3.749
    y_m: 0.114
    yaw_deg: -6.0
- name: r5
  start:
    x_m: -0.728
    y_m: -1.664
    yaw_deg: 160.0
