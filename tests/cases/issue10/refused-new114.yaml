duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 60.0
      spacing_m: 1.22
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 6.52
      kind: gerono
      laps: 1.0
      speed_mps: 0.32
  start:
    heading_deg: -61.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.57
    y_m: -0.01
    yaw_deg: -39.0
- name: r2
  start:
    x_m: -0.829
    y_m: 1.235
    yaw_deg: -126.0
- name: r3
  start:
    x_m: -0.095
    y_m: -0.781
    yaw_deg: 0.0
- name: r4
  start:
    x_m: -0.329
    y_m: 2.105
    yaw_deg: -169.0
- name: r5
  start:
    x_m: -3.725
    y_m: 0.155
    yaw_deg: -148.0
- name: r6
  start:
    x_m: -1.118
    y_m: 3.451
    yaw_deg: 101.0
- name: r7
  start:
    x_m: -0.697
    y_m: 1.885
    yaw_deg: -45.0
- name: r8
  start:
    x_m: -0.943
    y_m: 3.654
    yaw_deg: -1.0
