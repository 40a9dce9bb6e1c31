duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 100.0
      spacing_m: 0.72
  t_s: 0
name: generated
reference:
  segments:
  - eight:
      laps: 1.0
      radius_m: 2.82
      speed_mps: 0.45
  start:
    heading_deg: -123.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -0.655
    y_m: 0.459
    yaw_deg: 3.0
- name: r2
  start:
    x_m: -0.197
    y_m: -0.527
    yaw_deg: 165.0
- name: r3
  start:
    x_m: -1.703
    y_m: -0.52
    yaw_deg: -175.0
- name: r4
  start:
    x_m: 3.339
    y_m: 0.175
    yaw_deg: -0.0
- name: r5
  start:
    x_m: -1.117
    y_m: 0.631
    yaw_deg: 152.0
