duration_s: 60.0
formation:
- shape:
    column:
      spacing_m: 1.2
  t_s: 0
name: generated
reference:
  segments:
  - eight:
      laps: 1.0
      radius_m: 5.0
      speed_mps: 0.34
  start:
    heading_deg: 16.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.87
    y_m: 0.0
    yaw_deg: -0.0
- name: r2
  start:
    x_m: -1.79
    y_m: -1.831
    yaw_deg: -0.0
- name: r3
  start:
    x_m: -4.567
    y_m: -1.267
    yaw_deg: -105.0
- name: r4
  start:
    x_m: -2.602
    y_m: -1.037
    yaw_deg: -0.0
- name: r5
  start:
    x_m: -3.703
    y_m: -0.991
    yaw_deg: -25.0
- name: r6
  start:
    x_m: -8.136
    y_m: -1.737
    yaw_deg: 0.0
- name: r7
  start:
    x_m: -4.941
    y_m: -1.985
    yaw_deg: 135.0
- name: r8
  start:
    x_m: -7.505
    y_m: -2.315
    yaw_deg: -0.0
