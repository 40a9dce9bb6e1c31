duration_s: 60.0
formation:
- shape:
    column:
      spacing_m: 1.37
  t_s: 0
name: generated
reference:
  segments:
  - eight:
      laps: 1.0
      radius_m: 2.98
      speed_mps: 0.28
  start:
    heading_deg: -180.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.66
    y_m: 0.0
    yaw_deg: -24.0
- name: r2
  start:
    x_m: 0.663
    y_m: 0.843
    yaw_deg: 49.0
- name: r3
  start:
    x_m: 4.74
    y_m: 0.0
    yaw_deg: 0.0
- name: r4
  start:
    x_m: 2.265
    y_m: -1.023
    yaw_deg: 0.0
- name: r5
  start:
    x_m: 5.29
    y_m: -0.495
    yaw_deg: 164.0
- name: r6
  start:
    x_m: 7.789
    y_m: 0.033
    yaw_deg: -12.0
